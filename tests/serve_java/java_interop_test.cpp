// `pwmerge serve` against LCM's other implementation: LCM's Java library (Debian's liblcm-java),
// the classes lcm-gen --java makes from formats/lcm/*.lcm, and examples/java/RoutingClient.
// Decisions the Java side decodes must equal `pwmerge route --json` bit for bit (scores as
// doubles), through an event log written and read by Java (lcm.logging.Log) and live through
// LCM's tcpq hub (lcm.lcm.TCPService). The hub listens on every interface, so it only ever runs
// inside a network namespace this test makes (unshare -n: loopback only); where namespaces are
// not available those cases skip, never falling back to the host network.
#include "util/test_util.h"

#include <pwmerge/formats/json.h>

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <sys/wait.h>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

constexpr int kExperts = 5, kEpisodes = 10;

// Runs a bash script; returns its exit code, with stdout and stderr in `output`.
int run_bash(const std::string& script, const fs::path& dir, std::string* output = nullptr) {
  const fs::path file = dir / "script.sh", log = dir / "script.log";
  std::ofstream(file) << script;
  const int status = std::system(("bash " + file.string() + " >" + log.string() + " 2>&1").c_str());
  if (output) *output = read_text(log.string());
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
}

std::string java(const std::string& args) {
  return std::string(PWMERGE_JAVA) + " -cp " + PWMERGE_JAVA_CLASSPATH + " RoutingClient " + args;
}

std::vector<InputJson> json_lines(const fs::path& file) {
  std::vector<InputJson> out;
  std::istringstream lines(read_text(file.string()));
  for (std::string line; std::getline(lines, line);) out.push_back(parse_json_strict(line, file.string()));
  return out;
}

bool network_namespaces_available() { return std::system("unshare -n true >/dev/null 2>&1") == 0; }

class JavaInterop : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts " + std::to_string(kExperts) + " --contexts " + std::to_string(kEpisodes) +
                      " --seed 7 --out " + bank()),
              0);
    std::string out, err;
    ASSERT_EQ(run_cli("route --experts-dir " + bank() + "/experts --context " + contexts() + " --json", &out, &err), 0) << err;
    route_ = parse_json_strict(out, "route --json");
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  static std::string contexts() { return bank() + "/contexts.safetensors"; }
  static fs::path dir() { return dir_->path(); }

  // Every decision the Java client decoded is `pwmerge route`'s for the same episode.
  static void expect_route_decisions(const std::vector<InputJson>& decoded) {
    const InputJson& expected = route_["decisions"];
    ASSERT_EQ(decoded.size(), expected.size());
    for (std::size_t e = 0; e < decoded.size(); ++e) {
      const InputJson& d = decoded[e];
      const InputJson& want = expected[e];
      SCOPED_TRACE("episode " + std::to_string(e));
      EXPECT_EQ(d["episode_id"], e);
      EXPECT_EQ(d["error"], "");
      EXPECT_EQ(d["expert_names"], route_["experts"]);
      EXPECT_EQ(d["k"], want["k"]);
      EXPECT_EQ(d["selected"], want["selected"]);
      // Parsed from Java's and nlohmann's shortest round-trip decimals: equal doubles, bit for bit.
      EXPECT_EQ(d["weights"].get<std::vector<double>>(), want["weights"].get<std::vector<double>>());
      EXPECT_EQ(d["scores"].get<std::vector<double>>(), want["scores"].get<std::vector<double>>());
    }
  }

  static std::unique_ptr<TempDir> dir_;
  static InputJson route_;
};
std::unique_ptr<TempDir> JavaInterop::dir_;
InputJson JavaInterop::route_;

TEST_F(JavaInterop, AContextLogWrittenByJavaIsAnsweredAsRouteAnswersAndJavaReadsTheDecisionLog) {
  const fs::path in = dir() / "java-contexts.log", out = dir() / "decisions.log", decoded = dir() / "from-log.jsonl";
  std::string output;
  ASSERT_EQ(run_bash(java("write-log " + in.string() + " " + contexts()), dir(), &output), 0) << output;
  std::string err;
  ASSERT_EQ(run_cli("serve --experts-dir " + bank() + "/experts --lcm-url 'file://" + in.string() + "?mode=r' --decision-url 'file://" +
                        out.string() + "?mode=w'",
                    nullptr, &err),
            0)
      << err;
  EXPECT_NE(err.find("answered " + std::to_string(kEpisodes) + " contexts, 0 of them with an error"), std::string::npos) << err;
  ASSERT_EQ(run_bash(java("read-log " + out.string() + " " + decoded.string()), dir(), &output), 0) << output;
  expect_route_decisions(json_lines(decoded));
}

TEST_F(JavaInterop, LcmSpysTypeDatabaseNamesBothChannelsTypes) {
  const fs::path in = dir() / "spy-contexts.log", out = dir() / "spy-decisions.log";
  std::string output;
  ASSERT_EQ(run_bash(java("write-log " + in.string() + " " + contexts()), dir(), &output), 0) << output;
  ASSERT_EQ(run_cli("serve --experts-dir " + bank() + "/experts --lcm-url 'file://" + in.string() + "?mode=r' --decision-url 'file://" +
                    out.string() + "?mode=w'"),
            0);
  // lcm-spy's lookup by fingerprint, over a log C++ wrote (decisions) and one Java wrote (contexts).
  ASSERT_EQ(run_bash(java("spy-types " + out.string()) + " 2>/dev/null", dir(), &output), 0) << output;
  EXPECT_NE(output.find("PWMERGE_DECISION pwmerge_lcm.routing_decision_t"), std::string::npos) << output;
  ASSERT_EQ(run_bash(java("spy-types " + in.string()) + " 2>/dev/null", dir(), &output), 0) << output;
  EXPECT_NE(output.find("PWMERGE_CONTEXT pwmerge_lcm.routing_context_t"), std::string::npos) << output;
}

// The hub, serve and the client inside a network namespace that has only loopback.
std::string in_namespace(const std::string& body) {
  return "set -u\nexec unshare -n bash -c '\nip link set lo up || exit 90\n" + body + "'\n";
}

// Waits (up to 30 s) until the serve writing `err` has subscribed.
std::string wait_for_serving(const fs::path& err) {
  return "for i in $(seq 600); do grep -q \"pwmerge: serving\" " + err.string() + " && break; sleep 0.05; done\n";
}

std::string start_hub(const fs::path& dir) {
  return std::string(PWMERGE_JAVA) + " -cp " + PWMERGE_LCM_JAR + " lcm.lcm.TCPService 7700 >" + (dir / "hub.log").string() +
         " 2>&1 &\nhub=$!\n"
         // Ready once it accepts a connection.
         "for i in $(seq 200); do (exec 3<>/dev/tcp/127.0.0.1/7700) 2>/dev/null && break; sleep 0.05; done\n";
}

TEST_F(JavaInterop, DecisionsThroughLcmsTcpqHubEqualRoute) {
  if (!network_namespaces_available()) GTEST_SKIP() << "network namespaces (unshare -n) are not available here: the tcpq hub is not started";
  const fs::path decoded = dir() / "tcpq.jsonl";
  const std::string body = start_hub(dir()) + std::string(PWMERGE_CLI_PATH) + " serve --experts-dir " + bank() +
                           "/experts --lcm-url tcpq://127.0.0.1:7700 2>" + (dir() / "serve.err").string() + " &\nserve=$!\n" +
                           // The client republishes an unanswered context every second: started
                           // before serve subscribes (a slow, sanitized start), it would only queue
                           // duplicates for serve to answer.
                           wait_for_serving(dir() / "serve.err") +
                           java("route tcpq://127.0.0.1:7700 " + contexts() + " " + decoded.string() + " 120") +
                           "\nclient=$?\n"
                           "kill -INT $serve; wait $serve; served=$?\n"
                           "kill $hub; wait $hub\n"
                           "echo client=$client serve=$served\n";
  std::string output;
  ASSERT_EQ(run_bash(in_namespace(body), dir(), &output), 0) << output;
  EXPECT_NE(output.find("client=0 serve=0"), std::string::npos) << output << read_text((dir() / "serve.err").string());
  expect_route_decisions(json_lines(decoded));
}

TEST_F(JavaInterop, LcmLogplayerReplaysAJavaWrittenContextLogIntoTheServiceThroughTheHub) {
  if (!network_namespaces_available()) GTEST_SKIP() << "network namespaces (unshare -n) are not available here: the tcpq hub is not started";
  const fs::path in = dir() / "player-contexts.log", out = dir() / "player-decisions.log", decoded = dir() / "player.jsonl";
  std::string output;
  ASSERT_EQ(run_bash(java("write-log " + in.string() + " " + contexts()), dir(), &output), 0) << output;
  const fs::path err = dir() / "player-serve.err";
  // LCM's C log player publishes each logged context on the hub; serve writes its decisions to a log.
  const std::string body = start_hub(dir()) + std::string(PWMERGE_CLI_PATH) + " serve --experts-dir " + bank() +
                           "/experts --lcm-url tcpq://127.0.0.1:7700 --decision-url file://" + out.string() +
                           "?mode=w --max-messages " + std::to_string(kEpisodes) + " 2>" + err.string() + " &\nserve=$!\n" +
                           wait_for_serving(err) +
                           "sleep 0.5\nlcm-logplayer --speed=1000 --lcm-url=tcpq://127.0.0.1:7700 " + in.string() + "\n" +
                           "(sleep 60; kill -9 $serve) 2>/dev/null &\nwatchdog=$!\n"
                           "wait $serve; echo serve=$?\nkill $watchdog 2>/dev/null\nkill $hub; wait $hub\nexit 0\n";
  ASSERT_EQ(run_bash(in_namespace(body), dir(), &output), 0) << output;
  EXPECT_NE(output.find("serve=0"), std::string::npos) << output << read_text(err.string());
  ASSERT_EQ(run_bash(java("read-log " + out.string() + " " + decoded.string()), dir(), &output), 0) << output;
  expect_route_decisions(json_lines(decoded));
}

TEST_F(JavaInterop, ServeStopsWithAClearErrorWhenTheHubDies) {
  if (!network_namespaces_available()) GTEST_SKIP() << "network namespaces (unshare -n) are not available here: the tcpq hub is not started";
  const fs::path err = dir() / "orphan.err";
  const std::string body = start_hub(dir()) + std::string(PWMERGE_CLI_PATH) + " serve --experts-dir " + bank() +
                           "/experts --lcm-url tcpq://127.0.0.1:7700 2>" + err.string() + " &\nserve=$!\n" +
                           wait_for_serving(err) +
                           "kill -9 $hub; wait $hub\n"
                           "(sleep 60; kill -9 $serve) 2>/dev/null &\nwatchdog=$!\n"
                           "wait $serve; echo serve=$?\nkill $watchdog 2>/dev/null\n";
  std::string output;
  ASSERT_EQ(run_bash(in_namespace(body), dir(), &output), 0) << output;
  EXPECT_NE(output.find("serve=1"), std::string::npos) << output;
  const std::string log = read_text(err.string());
  EXPECT_NE(log.find("pwmerge: error: 127.0.0.1:7700: LCM stopped receiving on tcpq://127.0.0.1:7700"), std::string::npos) << log;
}

}  // namespace
}  // namespace pwmerge::test
