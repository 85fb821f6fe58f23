// The single-process Comm (see upperface/base/comm.hpp).
#include "upperface/base/comm.hpp"

#include <algorithm>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {
class SingleProcess final : public Comm {
 public:
  int rank() const override { return 0; }
  int size() const override { return 1; }
  std::vector<std::string> allgather(const std::string& mine) const override { return {mine}; }
  void alltoallv(std::span<const float> send, std::span<const int> send_counts, std::span<float> recv,
                 std::span<const int> recv_counts) const override {
    if (send_counts.size() != 1 || recv_counts.size() != 1 || send_counts[0] != recv_counts[0] ||
        send.size() < size_t(send_counts[0]) || recv.size() < size_t(recv_counts[0]))
      throw Error("alltoallv: counts do not match one process");
    std::copy_n(send.begin(), send_counts[0], recv.begin());
  }
  void allgatherv(std::span<const float> mine, std::span<float> all,
                  std::span<const int> counts) const override {
    if (counts.size() != 1 || mine.size() != size_t(counts[0]) || all.size() < mine.size())
      throw Error("allgatherv: counts do not match one process");
    std::copy(mine.begin(), mine.end(), all.begin());
  }
  bool any(bool mine) const override { return mine; }
};
}  // namespace

const Comm& single_process() {
  static const SingleProcess c;
  return c;
}

}  // namespace upperface
