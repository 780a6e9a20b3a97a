// `static --hash-cache DIR`: a second compile against the same inputs takes their digests from
// the cache, says so in the manifest, and writes the same output bytes; verify and
// verify --recompute accept it; a cache inside an input is refused before anything is written.
#include "util/test_util.h"

#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <thread>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

TEST(CliHashCache, ASecondCompileTakesTheInputDigestsFromTheCacheAndWritesTheSameBytes) {
  TempDir dir;
  const std::string bank = dir / "bank", cache = dir / "digests";
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --out " + bank), 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));  // older than the cache's settle time
  const std::string common = "static --method ties --base " + bank + "/base --experts-dir " + bank + "/experts --hash-cache " + cache + " --out ";
  ASSERT_EQ(run_cli(common + (dir / "first")), 0);
  ASSERT_EQ(run_cli(common + (dir / "second")), 0);
  ASSERT_EQ(run_cli("static --method ties --base " + bank + "/base --experts-dir " + bank + "/experts --out " + (dir / "uncached")), 0);

  const Json first = read_ordered_json_file(dir / "first/pwmerge.json");
  const Json second = read_ordered_json_file(dir / "second/pwmerge.json");
  const Json uncached = read_ordered_json_file(dir / "uncached/pwmerge.json");
  EXPECT_FALSE(first["inputs"].contains("digests_from_cache")) << "every input was read the first time";
  ASSERT_TRUE(second["inputs"].contains("digests_from_cache"));
  // Every input file: the base's and each expert's config and weights (and its metadata).
  std::size_t inputs = second["inputs"]["base"]["files"].size();
  for (const auto& e : second["inputs"]["experts"]) inputs += e["files"].size();
  EXPECT_EQ(second["inputs"]["digests_from_cache"].size(), inputs);
  EXPECT_EQ(second["inputs"]["digests_from_cache"][0], "base/" + second["inputs"]["base"]["files"][0]["path"].get<std::string>());
  Json stripped = second["inputs"];
  stripped.erase("digests_from_cache");
  EXPECT_EQ(stripped, uncached["inputs"]) << "the cached digests are the files' digests";
  EXPECT_EQ(second["outputs"], uncached["outputs"]);
  for (const auto& f : regular_files_below(dir / "uncached")) {
    if (f == "pwmerge.json") continue;
    EXPECT_EQ(read_file(dir / ("second/" + f)), read_file(dir / ("uncached/" + f))) << f;
  }

  std::string err;
  EXPECT_EQ(run_cli("verify --base " + bank + "/base " + (dir / "second"), nullptr, &err), 0) << err;
  EXPECT_EQ(run_cli("verify --base " + bank + "/base --recompute --experts-dir " + bank + "/experts " + (dir / "second"), nullptr, &err), 0)
      << err;

  // A cache inside an input folder would change that input: refused, nothing created.
  const std::string inside = bank + "/base/.digests";
  EXPECT_EQ(run_cli("static --method wa --base " + bank + "/base --experts-dir " + bank + "/experts --hash-cache " + inside + " --out " +
                        (dir / "refused"),
                    nullptr, &err),
            2);
  EXPECT_NE(err.find("digest cache lies inside"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(inside));
  EXPECT_FALSE(fs::exists(dir / "refused"));
}

}  // namespace
}  // namespace pwmerge::test
