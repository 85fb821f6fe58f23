// Fuzz harness: session JSON (the files it names need not exist).
#include "upperface/formats/session.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(session) {
  upperface::SessionLoadOptions opt;
  opt.require_files = false;
  const auto s = upperface::load_session(upperface::fuzz::write_input(data, size, "in.session.json"), opt);
  (void)upperface::session_to_json(s, upperface::fuzz::scratch());
}
