// The MPI Comm of MpiRun (see mpi_run.hpp): MPI_COMM_WORLD with errors returned, each failing call an Error.
#include "mpi_run.hpp"

// MPI's C API only (the deprecated C++ bindings would need libmpi_cxx).
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>

#include <cstdlib>
#include <exception>
#include <numeric>
#include <string>
#include <vector>

#include "upperface/base/error.hpp"

namespace upperface::cli {

namespace {

void check(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char msg[MPI_MAX_ERROR_STRING] = {};
  int len = 0;
  MPI_Error_string(rc, msg, &len);
  throw Error(std::string("MPI: ") + what + " failed (" + std::string(msg, size_t(len)) +
              "); another rank may have died: resume the run from its last state");
}

std::vector<int> displacements(std::span<const int> counts) {
  std::vector<int> d(counts.size(), 0);
  for (size_t i = 1; i < counts.size(); ++i) d[i] = d[i - 1] + counts[i - 1];
  return d;
}

class MpiComm final : public Comm {
 public:
  MpiComm() {
    check(MPI_Comm_rank(MPI_COMM_WORLD, &rank_), "MPI_Comm_rank");
    check(MPI_Comm_size(MPI_COMM_WORLD, &size_), "MPI_Comm_size");
  }
  int rank() const override { return rank_; }
  int size() const override { return size_; }

  std::vector<std::string> allgather(const std::string& mine) const override {
    if (mine.size() > size_t(INT32_MAX)) throw Error("MPI: a gathered message exceeds 2 GB");
    int n = int(mine.size());
    std::vector<int> counts(size_t(size_), 0);
    check(MPI_Allgather(&n, 1, MPI_INT, counts.data(), 1, MPI_INT, MPI_COMM_WORLD), "MPI_Allgather");
    const auto displs = displacements(counts);
    std::string all(size_t(displs.back() + counts.back()), '\0');
    check(MPI_Allgatherv(mine.data(), n, MPI_BYTE, all.data(), counts.data(), displs.data(), MPI_BYTE,
                         MPI_COMM_WORLD),
          "MPI_Allgatherv");
    std::vector<std::string> out;
    for (int r = 0; r < size_; ++r)
      out.push_back(all.substr(size_t(displs[size_t(r)]), size_t(counts[size_t(r)])));
    return out;
  }

  void alltoallv(std::span<const float> send, std::span<const int> send_counts, std::span<float> recv,
                 std::span<const int> recv_counts) const override {
    if (send_counts.size() != size_t(size_) || recv_counts.size() != size_t(size_))
      throw Error("MPI: alltoallv needs one count per rank");
    const auto sd = displacements(send_counts), rd = displacements(recv_counts);
    if (size_t(sd.back() + send_counts.back()) > send.size() ||
        size_t(rd.back() + recv_counts.back()) > recv.size())
      throw Error("MPI: alltoallv buffers are smaller than their counts");
    check(MPI_Alltoallv(send.data(), send_counts.data(), sd.data(), MPI_FLOAT, recv.data(),
                        recv_counts.data(), rd.data(), MPI_FLOAT, MPI_COMM_WORLD),
          "MPI_Alltoallv");
  }

  void allgatherv(std::span<const float> mine, std::span<float> all,
                  std::span<const int> counts) const override {
    if (counts.size() != size_t(size_) || mine.size() != size_t(counts[size_t(rank_)]))
      throw Error("MPI: allgatherv counts do not match the ranks");
    const auto d = displacements(counts);
    if (size_t(d.back() + counts.back()) > all.size()) throw Error("MPI: allgatherv buffer too small");
    check(MPI_Allgatherv(mine.data(), int(mine.size()), MPI_FLOAT, all.data(), counts.data(), d.data(),
                         MPI_FLOAT, MPI_COMM_WORLD),
          "MPI_Allgatherv");
  }

  bool any(bool mine) const override {
    int in = mine ? 1 : 0, out = 0;
    check(MPI_Allreduce(&in, &out, 1, MPI_INT, MPI_LOR, MPI_COMM_WORLD), "MPI_Allreduce");
    return out != 0;
  }

 private:
  int rank_ = 0, size_ = 1;
};

}  // namespace

bool launched_by_mpi() {
  // Open MPI's mpirun; PMIx (Open MPI 4+, srun --mpi=pmix); PMI-1/2 (MPICH's hydra, srun --mpi=pmi2).
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_SIZE"})
    if (std::getenv(v)) return true;
  return false;
}

MpiRun::MpiRun() : exceptions_at_start_(std::uncaught_exceptions()) {
  if (!launched_by_mpi()) {
    comm_ = &single_process();
    return;
  }
  int provided = 0;
  // Only the main thread calls MPI; the worker threads compute.
  if (MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided) != MPI_SUCCESS)
    throw Error("MPI: MPI_Init_thread failed (started by mpirun/srun, but MPI could not start)");
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  owned_ = std::make_unique<MpiComm>();
  comm_ = owned_.get();
}

MpiRun::~MpiRun() {
  if (!owned_) return;
  // An error on this rank: exit without MPI_Finalize (which would wait for ranks blocked in a
  // collective); mpirun sees the rank fail and ends the job.
  if (std::uncaught_exceptions() > exceptions_at_start_) return;
  MPI_Finalize();
}

}  // namespace upperface::cli
