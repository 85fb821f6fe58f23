// One include compiled with a core stage's own include flags (tests/CMakeLists.txt, "layering: ...").
#include UPPERFACE_PROBE_HEADER
