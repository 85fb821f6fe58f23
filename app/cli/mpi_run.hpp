// MPI for the commands that share their work between the ranks of a job (train, corpus build, eval).
//
//   MpiRun mpi;                        // first thing in the command
//   run_training(opt, progress, on_epoch, mpi.comm());
//
// Launched by mpirun or srun (their environment says so), MpiRun initialises MPI and its comm() is
// MPI_COMM_WORLD; otherwise MPI is never touched and comm() is this process alone, so the program
// runs without mpirun exactly as it does without MPI. MPI is finalised when the command returns; when
// it leaves by an exception (an error on this rank) it is not, so that mpirun notices the failed
// rank and ends the others instead of waiting for them in a collective.
#pragma once
#include <memory>

#include "upperface/base/comm.hpp"

namespace upperface::cli {

class MpiRun {
 public:
  MpiRun();
  ~MpiRun();
  MpiRun(const MpiRun&) = delete;
  MpiRun& operator=(const MpiRun&) = delete;
  const Comm& comm() const { return *comm_; }
  int rank() const { return comm_->rank(); }
  bool root() const { return comm_->rank() == 0; }

 private:
  std::unique_ptr<Comm> owned_;
  const Comm* comm_ = nullptr;
  int exceptions_at_start_ = 0;
};

// Whether this process was started as one rank of an MPI job (mpirun, or srun with PMIx/PMI2).
bool launched_by_mpi();

}  // namespace upperface::cli
