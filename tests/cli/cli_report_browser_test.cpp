// report.html in a real browser: headless Chromium (Debian's `chromium`) loads the page of a
// recipe run with no network at all (a new network namespace), runs its script and must log no
// console error; the DOM it ends with has one table row per output and every chart. Skipped,
// saying why, where chromium or an unprivileged network namespace (unshare -n / -rn) is missing:
// scripts/install-deps.sh does not install the browser (apt-get install chromium fetched 122 MB
// and used 414 MB of disk here, on every CI run).
#include "util/test_util.h"

#include <pwmerge/formats/json.h>

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

TEST(ReportInBrowser, LoadsWithoutConsoleErrorsAndShowsEveryOutput) {
  if (!fs::exists("/usr/bin/chromium")) GTEST_SKIP() << "chromium is not installed (apt-get install chromium to run this test)";
  const char* isolate = std::system("unshare -n true 2>/dev/null") == 0 ? "unshare -n" : std::system("unshare -rn true 2>/dev/null") == 0 ? "unshare -rn" : nullptr;
  if (!isolate) GTEST_SKIP() << "no network namespace can be made here; the browser is only ever run without network";
  TempDir dir;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 4 --out " + (dir / "bank")), 0);
  write_file(dir / "recipe.yaml", "experts_dir: bank/experts\noutput: {dir: out, format: adapter}\nevaluate: {proxies: true}\nmerges:\n"
                                  "  - {method: wa}\n  - {method: ties, lambda: [0.5, 1], density: [0.1, 0.3]}\n  - {method: tsv}\n");
  ASSERT_EQ(run_cli("run " + (dir / "recipe.yaml")), 0);
  const std::string command = std::string(isolate) +
                              " /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-background-networking "
                              "--disable-component-update --no-first-run --user-data-dir=" + (dir / "profile") +
                              " --enable-logging=stderr --v=0 --dump-dom file://" + (dir / "out/report.html") + " > " + (dir / "dom.html") +
                              " 2> " + (dir / "browser.log");
  ASSERT_EQ(std::system(("timeout 120 " + command).c_str()), 0) << read_text(dir / "browser.log");
  const std::string log = read_text(dir / "browser.log"), dom = read_text(dir / "dom.html");
  EXPECT_EQ(count_of(log, ":CONSOLE"), 0u) << log;
  EXPECT_EQ(count_of(dom, "<tr class=\"point\">"), 6u);  // wa, ties x 2 densities x 2 lambdas, tsv
  for (const char* chart : {"id=\"heatmap\"", "id=\"time-bars\"", "id=\"memory-bars\""}) EXPECT_EQ(count_of(dom, chart), 1u) << chart;
  EXPECT_EQ(count_of(dom, "class=\"chart curve\""), 3u);  // one per method
}

}  // namespace
}  // namespace pwmerge::test
