// `pwmerge serve` end to end: URL rules, replaying a context log, graceful shutdown.
#include "serve/serve_fixture.h"

#include <pwmerge/formats/context_file.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/routing_messages.h>

#include <lcm/lcm-cpp.hpp>

#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <sys/wait.h>

namespace pwmerge::test {
namespace {

TEST(ServeCli, RefusesUrlsThatCouldReachTheNetworkOrAreNotExplicit) {
  const TinyRoutingBank tiny;
  const std::string experts = "--expert " + tiny.folders[0] + " --expert " + tiny.folders[1];
  struct Case {
    std::string flags;
    const char* expected;
  };
  for (const Case& c : std::vector<Case>{{"--lcm-url ''", "is empty"},
                                         {"--lcm-url udpm://239.255.76.67:7667", "\"udpm\""},
                                         {"--lcm-url 'udpm://239.255.76.67:7667?ttl=0'", "\"udpm\""},
                                         {"--lcm-url PWMERGE", "names no provider"},
                                         {"--lcm-url ://x", "names no provider"},
                                         {"--lcm-url tcpq://10.1.2.3:7700", "only allowed to 127.0.0.1"},
                                         {"--lcm-url tcpq://127.0.0.1:99999", "port"},
                                         {"--lcm-url memq://somewhere", "memq takes none"},
                                         {"--lcm-url memq:// --decision-url udpm://", "--decision-url"},
                                         {"--lcm-url file://", "names no log file"},
                                         {"--lcm-url 'file:///tmp/x.log?mode=a'", "mode=a"},
                                         // A log read for contexts cannot also take the decisions.
                                         {"--lcm-url 'file:///tmp/x.log?mode=r'", "--decision-url file:///OUT.log?mode=w"},
                                         {"--lcm-url 'file:///tmp/x.log?mode=w'", "opened for writing"},
                                         {"--lcm-url memq:// --context-channel A --decision-channel A", "own decisions"},
                                         {"--lcm-url memq:// --select top0", "--select top0"},
                                         // pwmerge read the first mode, LCM the last: the input log was truncated.
                                         {"--lcm-url 'file:///tmp/x.log?mode=r&mode=w'", "\"mode\" twice"},
                                         // A decision log never replaces a file unless --force, and never an input.
                                         {"--lcm-url memq:// --decision-url 'file://" + tiny.folders[0] + "/adapter_config.json?mode=w'",
                                          "exists; pass --force"},
                                         {"--lcm-url memq:// --force --decision-url 'file://" + tiny.folders[0] + "/adapter_config.json?mode=w'",
                                          "lies inside the input"}}) {
    std::string err;
    EXPECT_EQ(run_cli("serve " + experts + " " + c.flags, nullptr, &err), 2) << c.flags << "\n" << err;
    EXPECT_NE(err.find("usage error"), std::string::npos) << c.flags << "\n" << err;
    EXPECT_NE(err.find(c.expected), std::string::npos) << c.flags << "\n" << err;
  }
  std::string err;
  EXPECT_EQ(run_cli("serve " + experts, nullptr, &err), 2) << err;  // --lcm-url is required
}

std::string base_name(const std::string& folder) {
  return folder.substr(folder.find_last_of('/') + 1);
}

// Replays a log of synth contexts through `pwmerge serve` and checks every decision in the
// decision log against the router run on the same episodes here.
TEST(ServeCli, ReplayedLogGetsTheRoutersDecisions) {
  TempDir dir;
  std::string out, err;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 6 --contexts 12 --out " + dir / "bank", &out, &err), 0) << err;
  const ContextFile file = ContextFile::open(dir / "bank/contexts.safetensors");
  ASSERT_EQ(file.episodes(), 12u);

  const std::string in_log = dir / "contexts.lcmlog", out_log = dir / "decisions.lcmlog";
  std::vector<std::int64_t> sent;
  {
    lcm::LogFile log(in_log, "w");
    ASSERT_TRUE(log.good());
    std::int64_t utime = 1;
    auto write = [&](const std::string& channel, std::vector<std::uint8_t> bytes) {
      lcm::LogEvent event;
      event.eventnum = 0;
      event.timestamp = utime++;
      event.channel = channel;
      event.datalen = static_cast<std::int32_t>(bytes.size());
      event.data = bytes.data();
      ASSERT_EQ(log.writeEvent(&event), 0);
    };
    for (std::uint64_t e = 0; e < file.episodes(); ++e) {
      const auto m = context_message(static_cast<std::int64_t>(500 + e), file.episode(e));
      std::vector<std::uint8_t> bytes(static_cast<std::size_t>(m.getEncodedSize()));
      ASSERT_GT(m.encode(bytes.data(), 0, static_cast<int>(bytes.size())), 0);
      write("PWMERGE_CONTEXT", bytes);
      sent.push_back(m.episode_id);
      if (e == 5) {
        write("PWMERGE_CONTEXT", {1, 2, 3});  // junk in the middle: answered, then serving goes on
        sent.push_back(kUnknownEpisode);
        write("OTHER_CHANNEL", bytes);  // not ours: no answer
      }
    }
  }
  std::vector<PeftAdapter> adapters;
  std::vector<std::string> names;
  for (const auto& expert : list_expert_folders(dir / "bank/experts")) {
    adapters.push_back(expert.open());
    names.push_back(base_name(expert.folder));
  }
  const ExpertBank bank = ExpertBank::build(std::move(adapters), nullptr);

  // The defaults, then other router flags: they must reach the service's router.
  RouterOptions top2;
  top2.selection = Selection{false, 2};
  top2.projection = ScoreProjection::kKeyValue;
  top2.score = ScoreKind::kRaw;
  const std::vector<std::pair<std::string, RouterOptions>> configs = {{"", RouterOptions{}}, {" --select top2 --proj kv --score raw", top2}};
  for (const auto& [flags, options] : configs) {
    SCOPED_TRACE(flags);
    // Each configuration replaces the previous decision log (--force: it exists).
    ASSERT_EQ(run_cli("serve --force --experts-dir " + dir / "bank/experts" + flags + " '--lcm-url=file://" + in_log +
                          "?mode=r&speed=0' '--decision-url=file://" + out_log + "?mode=w'",
                      &out, &err),
              0)
        << err;
    EXPECT_NE(err.find("answered 13 contexts, 1 of them with an error"), std::string::npos) << err;
    EXPECT_NE(err.find("end of log"), std::string::npos) << err;

    // The references: `pwmerge route` with the same flags, and the library router over the
    // same bank and options, run here.
    std::string route_out;
    ASSERT_EQ(run_cli("route --experts-dir " + dir / "bank/experts" + flags + " --jsonl --context " + dir / "bank/contexts.safetensors",
                      &route_out, &err),
              0)
        << err;
    std::vector<Json> routed;
    std::istringstream route_lines(route_out);
    for (std::string line; std::getline(route_lines, line);)
      if (Json j = parse_json_strict(line, "route --jsonl"); !j.contains("summary")) routed.push_back(std::move(j));
    ASSERT_EQ(routed.size(), file.episodes());
    const Router router = Router::build(bank, options);
    lcm::LogFile log(out_log, "r");
    ASSERT_TRUE(log.good());
    std::vector<pwmerge_lcm::routing_decision_t> decisions;
    while (const lcm::LogEvent* event = log.readNextEvent()) {
      EXPECT_EQ(event->channel, "PWMERGE_DECISION");
      pwmerge_lcm::routing_decision_t d;
      ASSERT_GT(d.decode(event->data, 0, event->datalen), 0);
      decisions.push_back(d);
    }
    ASSERT_EQ(decisions.size(), sent.size());
    std::size_t i = 0, multi = 0;
    for (std::uint64_t e = 0; e < file.episodes(); ++e, ++i) {
      const pwmerge_lcm::routing_decision_t& got = decisions[i];
      EXPECT_EQ(got.episode_id, sent[i]);
      ASSERT_TRUE(got.error.empty()) << got.error;
      const RoutingDecision want = router.route(file.episode(e));
      if (!options.selection.adaptive) {
        EXPECT_EQ(want.k, 2u);
      }
      EXPECT_EQ(got.k, static_cast<std::int32_t>(want.k)) << e;
      ASSERT_EQ(got.selected.size(), want.selected.size());
      for (std::size_t j = 0; j < want.selected.size(); ++j) EXPECT_EQ(got.selected[j], names[want.selected[j]]);
      EXPECT_EQ(got.weights, want.weights) << e;
      EXPECT_EQ(got.scores, want.scores) << e;
      EXPECT_EQ(got.expert_names, names);
      const Json& cli = routed[e];  // doubles round-trip exactly through JSON
      EXPECT_EQ(got.k, cli["k"].get<std::int32_t>()) << e;
      EXPECT_EQ(got.selected, cli["selected"].get<std::vector<std::string>>()) << e;
      EXPECT_EQ(got.weights, cli["weights"].get<std::vector<double>>()) << e;
      EXPECT_EQ(got.scores, cli["scores"].get<std::vector<double>>()) << e;
      multi += want.k > 1;
      if (e == 5) {
        ++i;
        EXPECT_EQ(decisions[i].episode_id, kUnknownEpisode);
        EXPECT_NE(decisions[i].error.find("fingerprint"), std::string::npos) << decisions[i].error;
      }
    }
    std::printf("replayed 12 episodes (%s): %zu decisions with k > 1\n", flags.empty() ? "defaults" : flags.c_str(), multi);
  }

  // --max-messages stops before the end of the log.
  ASSERT_EQ(run_cli("serve --force --experts-dir " + dir / "bank/experts" + " --max-messages 4 '--lcm-url=file://" + in_log +
                        "?mode=r&speed=0' '--decision-url=file://" + out_log + "?mode=w'",
                    &out, &err),
            0)
      << err;
  EXPECT_NE(err.find("answered --max-messages 4: answered 4 contexts"), std::string::npos) << err;
  lcm::LogFile log(out_log, "r");
  std::size_t written = 0;
  while (log.readNextEvent() != nullptr) ++written;
  EXPECT_EQ(written, 4u);
}

TEST(ServeCli, StopsWhenIdle) {
  const TinyRoutingBank tiny;
  const std::string experts = "--expert " + tiny.folders[0] + " --expert " + tiny.folders[1] + " --expert " + tiny.folders[2] +
                              " '--layers=blk\\.[0-9]+\\.to_k'";
  std::string err;
  // Nothing ever arrives on a memq of its own: the idle timeout ends it.
  ASSERT_EQ(run_cli("serve " + experts + " --lcm-url memq:// --idle-timeout 0.3", nullptr, &err), 0) << err;
  EXPECT_NE(err.find("idle for"), std::string::npos) << err;
  EXPECT_NE(err.find("answered 0 contexts"), std::string::npos) << err;
}

TEST(ServeCli, SigtermShutsDownGracefully) {
  const TinyRoutingBank tiny;
  TempDir dir;
  const std::string cmd = "timeout --preserve-status -s TERM 2 " + std::string(PWMERGE_CLI_PATH) + " serve --expert " + tiny.folders[0] +
                          " --expert " + tiny.folders[1] + " '--layers=blk\\.[0-9]+\\.to_k' --lcm-url memq:// 2>" + dir / "err";
  const int status = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
  std::ifstream f(dir / "err");
  std::stringstream text;
  text << f.rdbuf();
  EXPECT_NE(text.str().find("interrupted: answered 0 contexts"), std::string::npos) << text.str();
}

}  // namespace
}  // namespace pwmerge::test
