// pwmerge serve — the LCM routing service: one decision per context, until told to stop.
#include "common.h"
#include "merge_io.h"
#include "router_args.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/lcm_log.h>
#include <pwmerge/lcm_url.h>
#include <pwmerge/routing_service.h>

#include <lcm/lcm-cpp.hpp>

#include <filesystem>
#include <memory>

namespace pwmerge::cli {
namespace {

struct ServeArgs {
  std::string url;
  std::string decision_url;  // empty: the same as url
  bool force = false;        // replace an existing decision log
  ServiceChannels channels;
  std::uint64_t max_messages = 0;
  double idle_timeout_s = 0;
  unsigned threads = 1;
};

// How often the loop wakes to look at the interrupt flag and the idle clock.
constexpr int kPollMillis = 100;

LcmUrl checked_url(const std::string& flag, const std::string& url) {
  LcmUrl parsed;
  std::string error;
  if (!LcmUrl::parse(url, &parsed, &error)) throw UsageError(flag + ": " + error);
  return parsed;
}

std::unique_ptr<lcm::LCM> open_lcm(const LcmUrl& url) {
  auto lcm = std::make_unique<lcm::LCM>(url.url);
  if (!lcm->good()) throw_error(ErrorCategory::kIo, url.address, "LCM could not open " + url.url);
  return lcm;
}

int serve(const BankArgs& bank_args, const RouterArgs& router_args, const ServeArgs& args) {
  // Every cheap refusal comes before the bank is loaded.
  const LcmUrl in_url = checked_url("--lcm-url", args.url);
  const LcmUrl out_url = args.decision_url.empty() ? in_url : checked_url("--decision-url", args.decision_url);
  if (!in_url.readable()) throw UsageError("--lcm-url " + in_url.url + " is a log opened for writing; contexts are read from mode=r");
  if (!out_url.writable())
    throw UsageError("decisions cannot be written to " + out_url.url + " (a log opened for reading); give --decision-url file:///OUT.log?mode=w");
  std::string error;
  if (!args.channels.is_valid(&error)) throw UsageError(error);
  if (args.idle_timeout_s < 0) throw UsageError("--idle-timeout must be >= 0 seconds");
  const RouterOptions options = router_options_from(router_args);

  // A decision log is a new file: never an existing one unless --force, never an input.
  if (out_url.provider == "file") {
    std::error_code ec;
    if (!args.force && std::filesystem::exists(std::filesystem::symlink_status(out_url.address, ec)))
      throw UsageError("--decision-url: " + out_url.address + " exists; pass --force to replace it");
    std::vector<std::string> inputs = bank_args.experts;
    inputs.push_back(bank_args.experts_dir);
    inputs.push_back(bank_args.base);
    if (in_url.provider == "file") inputs.push_back(in_url.address);
    try {
      require_output_outside_inputs(out_url.address, inputs);
    } catch (const Error& e) {
      throw UsageError("--decision-url: " + std::string(e.what()));
    }
  }
  // liblcm trusts a log's event lengths (a crafted one crashes it): check the whole log first.
  if (in_url.replay()) check_lcm_log(in_url.address);
  const BankInputs inputs = open_bank_inputs(bank_args);
  const Router router = Router::build(*inputs.bank, options);
  RoutingService service(router, expert_names(*inputs.bank), args.threads);

  const std::unique_ptr<lcm::LCM> in = open_lcm(in_url);
  // One LCM object when both URLs are the same: memq queues are per object.
  const std::unique_ptr<lcm::LCM> separate_out = out_url.url == in_url.url ? nullptr : open_lcm(out_url);
  service.attach(*in, separate_out ? *separate_out : *in, args.channels);
  log_line("serving " + std::to_string(router.experts()) + " experts on " + std::to_string(router.layers().size()) +
           " scoring layers (" + options.selection.name() + "): contexts on " + args.channels.context + " at " + in_url.url +
           ", decisions on " + args.channels.decision + " at " + out_url.url);

  Stopwatch idle;
  std::string stopped = "interrupted";
  while (!interrupt_requested()) {
    if (args.max_messages != 0 && service.answered() >= args.max_messages) {
      stopped = "answered --max-messages " + std::to_string(args.max_messages);
      break;
    }
    const int handled = in->handleTimeout(kPollMillis);
    if (handled < 0) {
      // A signal interrupts LCM's wait with an error, and a replayed log reports its end as
      // one; anything else is a real failure.
      if (interrupt_requested()) break;
      if (!in_url.replay()) throw_error(ErrorCategory::kIo, in_url.address, "LCM stopped receiving on " + in_url.url);
      stopped = "end of log " + in_url.address;
      break;
    }
    if (handled > 0) idle = Stopwatch();
    else if (args.idle_timeout_s > 0 && idle.seconds() >= args.idle_timeout_s) {
      stopped = "idle for " + std::to_string(args.idle_timeout_s) + " s";
      break;
    }
  }
  log_line(stopped + ": answered " + std::to_string(service.answered()) + " contexts, " + std::to_string(service.failed()) +
           " of them with an error; " + std::to_string(service.publish_failures()) + " decisions could not be published");
  return service.publish_failures() == 0 ? kExitOk : kExitError;
}

}  // namespace

Command add_serve(CLI::App& app) {
  auto* cmd = app.add_subcommand("serve", "Route episode contexts received over LCM and publish one decision per context");
  auto bank = std::make_shared<BankArgs>();
  auto router = std::make_shared<RouterArgs>();
  auto args = std::make_shared<ServeArgs>();
  add_bank_options(cmd, *bank, "Base checkpoint folder (optional: only for the frozen-interface checks)");
  add_router_options(cmd, *router);
  cmd->add_option("--lcm-url", args->url, "Where contexts arrive: memq://, file:///LOG?mode=r[&speed=0] (replay) or tcpq://127.0.0.1:PORT")
      ->required();
  cmd->add_option("--decision-url", args->decision_url, "Where decisions go (default: --lcm-url); file:///LOG?mode=w writes a log");
  cmd->add_flag("--force", args->force, "Replace an existing decision log (file:// --decision-url)");
  cmd->add_option("--context-channel", args->channels.context, "Channel of pwmerge_lcm.routing_context_t messages")->capture_default_str();
  cmd->add_option("--decision-channel", args->channels.decision, "Channel of pwmerge_lcm.routing_decision_t messages")->capture_default_str();
  cmd->add_option("--max-messages", args->max_messages, "Exit after answering N contexts (0 = no limit)")->capture_default_str();
  cmd->add_option("--idle-timeout", args->idle_timeout_s, "Exit after this many seconds without a message (0 = never)")->capture_default_str();
  cmd->add_option("--threads", args->threads, "Threads sharing each decision's products (0 = all cores); the decisions do not depend on it")
      ->check(CLI::Range(0u, limits::max_worker_threads()))
      ->capture_default_str();
  return {cmd, [=] { return serve(*bank, *router, *args); }};
}

}  // namespace pwmerge::cli
