# upperface_base: errors, progress, atomic writes, parallel_for, the ranks of a run (Comm), CSV fields, SHA-256,
# the RNG, channels, types, versions, normalisation and the statistics (stats is used by eval and study, which do
# not depend on each other).
upperface_core_library(base)
target_link_libraries(upperface_base
  PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE Boost::headers)  # header-only Boost.Math, for stats.cpp only
target_compile_definitions(upperface_base PUBLIC EIGEN_MPL2_ONLY)
