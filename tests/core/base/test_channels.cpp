// The channel name table: order, names and OpenFace columns as MODEL.md fixes them.
#include <doctest/doctest.h>

#include "upperface/base/channels.hpp"

using namespace upperface;

TEST_CASE("channels are in the contract's order with OpenFace columns") {
  const char* names[] = {"AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "RX", "RY", "RZ"};
  for (int i = 0; i < kNumChannels; ++i) {
    CHECK(name(channel_at(i)) == names[i]);
    CHECK(channel_from_name(names[i]) == channel_at(i));
    CHECK(channel_from_name(info(channel_at(i)).openface_column) == channel_at(i));
    CHECK(is_au(channel_at(i)) == (i < 6));
  }
  CHECK(info(Channel::RY).openface_column == "pose_Ry");
  CHECK_FALSE(channel_from_name("AU03").has_value());
}
