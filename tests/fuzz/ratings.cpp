// Fuzz harness: study ratings CSVs, parsed in memory.
#include "fuzz.hpp"
#include "upperface/study/study_analysis.hpp"

UPPERFACE_FUZZER(ratings) {
  (void)upperface::study::parse_ratings(std::string_view(reinterpret_cast<const char*>(data), size),
                                        "in.ratings.csv");
}
