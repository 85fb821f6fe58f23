# README.md is the front door: at most MAX_BYTES (25 KB); reference belongs in docs/.
#   cmake -DREADME=path/README.md -DMAX_BYTES=25600 -P docs_size.cmake
if(NOT EXISTS "${README}")
  message(FATAL_ERROR "docs_size: ${README} does not exist")
endif()
file(SIZE "${README}" size)
if(size GREATER MAX_BYTES)
  message(FATAL_ERROR "docs_size: ${README} is ${size} bytes, over the ${MAX_BYTES}-byte limit: move reference to docs/")
endif()
message(STATUS "docs_size: ${README} is ${size} bytes (limit ${MAX_BYTES})")
