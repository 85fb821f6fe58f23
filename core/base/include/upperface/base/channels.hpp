// The nine output channels (AU01..RZ) and their one name table.
#pragma once
#include <array>
#include <optional>
#include <string_view>

namespace upperface {

enum class Channel : int { AU01 = 0, AU02, AU04, AU05, AU06, AU07, RX, RY, RZ };
inline constexpr int kNumChannels = 9;
inline constexpr int kNumAUs = 6;

struct ChannelInfo {
  Channel channel;
  std::string_view name;             // "AU01" ... "RZ"
  std::string_view openface_column;  // "AU01_r" ... "pose_Rz"
  std::string_view description;
};

inline constexpr std::array<ChannelInfo, kNumChannels> kChannelTable{{
    {Channel::AU01, "AU01", "AU01_r", "inner brow raiser"},
    {Channel::AU02, "AU02", "AU02_r", "outer brow raiser"},
    {Channel::AU04, "AU04", "AU04_r", "brow lowerer"},
    {Channel::AU05, "AU05", "AU05_r", "upper lid raiser"},
    {Channel::AU06, "AU06", "AU06_r", "cheek raiser"},
    {Channel::AU07, "AU07", "AU07_r", "lid tightener"},
    {Channel::RX, "RX", "pose_Rx", "head pitch (rad)"},
    {Channel::RY, "RY", "pose_Ry", "head yaw (rad)"},
    {Channel::RZ, "RZ", "pose_Rz", "head roll (rad)"},
}};

constexpr int index(Channel c) { return static_cast<int>(c); }
constexpr Channel channel_at(int i) { return static_cast<Channel>(i); }
constexpr const ChannelInfo& info(Channel c) { return kChannelTable[static_cast<size_t>(c)]; }
constexpr std::string_view name(Channel c) { return info(c).name; }
constexpr bool is_au(Channel c) { return index(c) < kNumAUs; }

// Accepts "AU01" or the OpenFace column "AU01_r" / "pose_Rx".
constexpr std::optional<Channel> channel_from_name(std::string_view s) {
  for (const auto& ci : kChannelTable)
    if (ci.name == s || ci.openface_column == s) return ci.channel;
  return std::nullopt;
}

}  // namespace upperface
