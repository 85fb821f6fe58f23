// The processes of one run and the few collectives the stages need to share work between them.
//
// A run is either this process alone (`single_process()`, what every entry point uses by default)
// or the ranks of an MPI job (the program provides a Comm over MPI_COMM_WORLD; the core does not
// link MPI). Every collective is called by every rank in the same order, from one thread.
// Results never depend on the reduction order of MPI: the stages gather what the ranks computed
// and combine it in a fixed order themselves, so that N ranks give the bits of one process.
#pragma once
#include <span>
#include <string>
#include <vector>

namespace upperface {

class Comm {
 public:
  virtual ~Comm() = default;
  virtual int rank() const = 0;  // 0 .. size()-1; rank 0 writes the run's files
  virtual int size() const = 0;
  // Every rank's `mine`, in rank order (sizes may differ between ranks).
  virtual std::vector<std::string> allgather(const std::string& mine) const = 0;
  // Personalised exchange: send[d] (send_counts[d] floats, laid out rank after rank) goes to rank d;
  // recv receives from each rank s in rank order, recv_counts[s] floats each.
  virtual void alltoallv(std::span<const float> send, std::span<const int> send_counts, std::span<float> recv,
                         std::span<const int> recv_counts) const = 0;
  // Every rank's `mine` (counts[r] floats from rank r), concatenated in rank order into `all`.
  virtual void allgatherv(std::span<const float> mine, std::span<float> all,
                          std::span<const int> counts) const = 0;
  // Whether any rank passes true (e.g. a stop request seen by one rank stops all at the same step).
  virtual bool any(bool mine) const = 0;
};

// This process alone: rank 0 of 1; the collectives copy their input.
const Comm& single_process();

// The contiguous share of [0, n) of `rank` among `ranks`: [n·rank/ranks, n·(rank+1)/ranks).
struct Share {
  long begin = 0, end = 0;
};
inline Share share_of(long n, int rank, int ranks) { return {n * rank / ranks, n * (rank + 1) / ranks}; }

}  // namespace upperface
