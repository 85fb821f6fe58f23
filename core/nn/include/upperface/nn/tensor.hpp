// Row-major matrix types and maps over plain float buffers, shared by the nn layers.
#pragma once
#include <Eigen/Core>

namespace upperface::nn {

// A (rows, cols) row-major matrix: row n of a (N, C) activation is C contiguous floats, as in llm.c.
using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatMap = Eigen::Map<RowMat>;
using CMatMap = Eigen::Map<const RowMat>;
using VecMap = Eigen::Map<Eigen::VectorXf>;
using CVecMap = Eigen::Map<const Eigen::VectorXf>;

}  // namespace upperface::nn
