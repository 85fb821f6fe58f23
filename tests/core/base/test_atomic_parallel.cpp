// write_atomic / AtomicFile (temp beside the file, removed on failure, errors naming the file),
// stale temporaries of dead processes cleared, parallel_for (every index once, a worker's exception reaches the caller) and csv_field.
#include <doctest/doctest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <fstream>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include "shared_data.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/csv.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/base/progress.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
std::vector<std::string> names_in(const fs::path& dir) {
  std::vector<std::string> n;
  for (const auto& e : fs::directory_iterator(dir)) n.push_back(e.path().filename().string());
  std::sort(n.begin(), n.end());
  return n;
}
std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
}  // namespace

TEST_CASE("write_atomic: the writer's temp file becomes the file, nothing else is left") {
  const auto dir = test::scratch("write_atomic_ok");
  fs::path seen;
  write_atomic(dir / "a.mp4", [&](const fs::path& tmp) {
    seen = tmp;
    CHECK(tmp.parent_path() == dir);
    CHECK(tmp.extension() == ".mp4");  // programs that pick the format by name see the right one
    CHECK_FALSE(fs::exists(dir / "a.mp4"));
    std::ofstream(tmp) << "new";
  });
  CHECK(slurp(dir / "a.mp4") == "new");
  CHECK_FALSE(fs::exists(seen));
  write_file_atomic(dir / "a.mp4", "replaced");
  CHECK(slurp(dir / "a.mp4") == "replaced");
  CHECK(names_in(dir) == std::vector<std::string>{"a.mp4"});
}

TEST_CASE("write_atomic: a failing writer leaves the old file and no temp file, the error names the file") {
  const auto dir = test::scratch("write_atomic_fail");
  write_file_atomic(dir / "keep.csv", "old");
  try {
    write_atomic(dir / "keep.csv", [&](const fs::path& tmp) {
      std::ofstream(tmp) << "half";
      throw std::runtime_error("disk on fire");
    });
    FAIL("expected an error");
  } catch (const FileError& e) {
    CHECK(e.path() == dir / "keep.csv");
    CHECK(std::string(e.what()).find("disk on fire") != std::string::npos);
  }
  CHECK(slurp(dir / "keep.csv") == "old");
  CHECK(names_in(dir) == std::vector<std::string>{"keep.csv"});
  // A writer that writes nothing is an error too, not an empty file.
  CHECK_THROWS_WITH_AS(write_atomic(dir / "none.csv", [](const fs::path&) {}),
                       doctest::Contains("nothing was written"), FileError);
  CHECK_FALSE(fs::exists(dir / "none.csv"));
  // Interrupted passes through unchanged (its work is resumable, not failed).
  CHECK_THROWS_AS(write_atomic(dir / "stop.csv",
                               [](const fs::path& tmp) {
                                 std::ofstream(tmp) << "x";
                                 throw Interrupted{};
                               }),
                  Interrupted);
  CHECK(names_in(dir) == std::vector<std::string>{"keep.csv"});
  CHECK_THROWS_WITH_AS(write_file_atomic(dir / "no" / "such" / "x.csv", "x"),
                       doctest::Contains("does not exist"), FileError);
}

TEST_CASE("AtomicFile: destroyed uncommitted, its temp file goes, committed, it replaces the file") {
  const auto dir = test::scratch("atomic_file");
  fs::path tmp;
  {
    AtomicFile f(dir / "v.mp4");
    tmp = f.temp();
    std::ofstream(tmp) << "partial";
    CHECK(fs::exists(tmp));
  }
  CHECK_FALSE(fs::exists(tmp));
  CHECK(fs::is_empty(dir));
  AtomicFile f(dir / "v.mp4");
  std::ofstream(f.temp()) << "done";
  f.commit();
  CHECK(slurp(dir / "v.mp4") == "done");
  CHECK(names_in(dir) == std::vector<std::string>{"v.mp4"});
}

namespace {
// The PID of a process that has ended (a child that exits at once, reaped).
pid_t dead_pid() {
  const pid_t pid = ::fork();
  REQUIRE(pid >= 0);
  if (pid == 0) ::_exit(0);
  int status = 0;
  ::waitpid(pid, &status, 0);
  return pid;
}
void touch(const fs::path& p, const std::string& text = "half") { std::ofstream(p, std::ios::binary) << text; }
}  // namespace

TEST_CASE("write_atomic: the first save into a folder removes temporaries that dead processes left") {
  const auto dir = test::scratch("write_atomic_stale");
  const std::string dead = std::to_string(dead_pid());
  const std::string self = std::to_string(::getpid());
  // Left by a save killed with -9, of this target and of another file of the folder.
  touch(dir / (".v.partial-" + dead + "-0.mp4"));
  touch(dir / (".other.partial-" + dead + "-7"));
  // Kept: a running process's (PID 1 always runs), this process's own, and names that only look alike.
  const std::vector<std::string> kept = {".v.partial-1-0.mp4", ".v.partial-" + self + "-99.mp4",
                                         ".v.partial-" + dead + ".mp4", "v.partial-" + dead + "-0.mp4",
                                         ".v.partial-" + dead + "-0x.mp4", ".notes.txt"};
  for (const auto& k : kept) touch(dir / k);
  write_file_atomic(dir / "v.mp4", "whole");
  CHECK(slurp(dir / "v.mp4") == "whole");
  std::vector<std::string> want = kept;
  want.push_back("v.mp4");
  std::sort(want.begin(), want.end());
  CHECK(names_in(dir) == want);

  // The function itself, called by a command on the folder it owns; again, it finds nothing.
  touch(dir / (".s.partial-" + dead + "-3.json"));
  CHECK(remove_stale_partials(dir) == 1);
  CHECK(remove_stale_partials(dir) == 0);
  CHECK(remove_stale_partials(dir / "missing") == 0);  // a folder that is not there: nothing, no throw
  CHECK(names_in(dir) == want);
}

TEST_CASE("parallel_for: every index exactly once, worker ids in range, results in per-index slots") {
  for (int threads : {1, 2, 5}) {
    const size_t n = 1000;
    std::vector<std::atomic<int>> hits(n);
    std::vector<double> out(n, 0.0);
    std::atomic<bool> bad_worker{false};
    parallel_for(n, threads, [&](size_t i, int worker) {
      if (worker < 0 || worker >= threads) bad_worker = true;
      ++hits[i];
      out[i] = double(i) * 0.5;
    });
    CHECK_FALSE(bad_worker.load());
    CHECK(std::all_of(hits.begin(), hits.end(), [](const std::atomic<int>& h) { return h.load() == 1; }));
    double sum = 0;
    for (double v : out) sum += v;  // index order: the same sum for any thread count
    CHECK(sum == 0.5 * double(n * (n - 1) / 2));
  }
  int calls = 0;
  parallel_for(0, 4, [&](size_t) { ++calls; });
  CHECK(calls == 0);
  parallel_for(3, 0, [&](size_t) { ++calls; });  // threads < 1 counts as 1
  CHECK(calls == 3);
}

TEST_CASE("parallel_for: more than one thread runs, and a worker's exception reaches the caller") {
  std::set<std::thread::id> ids;
  std::mutex mu;
  parallel_for(64, 2, [&](size_t) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    std::lock_guard<std::mutex> lock(mu);
    ids.insert(std::this_thread::get_id());
  });
  CHECK(ids.size() == 2);
  std::atomic<int> after{0};
  CHECK_THROWS_WITH_AS(parallel_for(10000, 2,
                                    [&](size_t i) {
                                      if (i == 3) throw Error("item 3 is bad");
                                      std::this_thread::sleep_for(std::chrono::microseconds(100));
                                      if (i > 200) ++after;
                                    }),
                       "item 3 is bad", Error);
  CHECK(after.load() < 9000);  // the failure stopped the hand-out of new indices
  CHECK_THROWS_AS(parallel_for(5, 3, [](size_t) { throw Interrupted{}; }), Interrupted);
}

TEST_CASE("csv_field quotes only what a CSV reader would misread") {
  CHECK(csv_field("plain") == "plain");
  CHECK(csv_field("") == "");
  CHECK(csv_field("a,b") == "\"a,b\"");
  CHECK(csv_field("say \"hi\"") == "\"say \"\"hi\"\"\"");
  CHECK(csv_field("two\nlines") == "\"two\nlines\"");
  CHECK(csv_field(" padded") == "\" padded\"");
  CHECK(csv_field("padded ") == "\"padded \"");
}
