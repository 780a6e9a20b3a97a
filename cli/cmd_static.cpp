// pwmerge static — a static merge of a whole bank, compiled to a checkpoint or an adapter.
#include "commands.h"
#include "common.h"
#include "merge_io.h"
#include "method_options.h"

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/interface.h>
#include <pwmerge/methods.h>
#include <pwmerge/ssr.h>

#include <cstdio>
#include <map>
#include <optional>

namespace pwmerge::cli {

MergeOptions merge_options_of(const StaticArgs& args) {
  MergeOptions merge;
  const auto method = parse_method(args.method);
  if (!method || method_info(*method).command != "static")
    throw UsageError("--method " + args.method + ": expected one of the static methods (" + method_help("static") + ")");
  merge.method = *method;
  if (args.space) {
    const auto space = parse_space(*args.space);
    if (!space) throw UsageError("--space " + *args.space + ": expected one of " + Json(find_merge_parameter("space")->choices).dump());
    merge.space = *space;
  }
  merge.lambdas = parse_lambda_list(args.lambda, "--lambda");
  for (const auto& [name, value] : args.numbers) merge.*numeric_option(name) = value;
  for (const auto& [name, value] : args.choices)
    if (value && !set_choice(merge, name, *value)) throw UsageError(find_merge_parameter(name)->flag() + " " + *value + ": not one of its choices");
  merge.seed = args.seed;
  if (merge.method == MergeMethod::kSSR && args.calib.empty()) throw UsageError("--method ssr needs calibration data: --calib FILE");
  if (merge.method != MergeMethod::kSSR && !args.calib.empty()) throw UsageError("--calib applies to --method ssr only");
  if (!args.weights.empty()) merge.weights = parse_number_list(args.weights, "--weights");
  return merge;
}

Json static_command(const StaticArgs& args) {
  Stopwatch clock;
  const MergeOptions merge = merge_options_of(args);

  const CompileOptions compile_options = compile_options_from(args.output, !args.bank.base.empty());
  std::string error;
  BankInputs in = open_bank_inputs(args.bank, [&](std::size_t experts) {
    if (!merge.is_valid(experts, &error)) throw UsageError(with_flag_names(error));
  });
  const ExpertBank& bank = *in.bank;
  CompileRequest request = in.request();
  const double load_s = clock.seconds();
  std::optional<CalibrationInput> calibration;
  if (!args.calib.empty()) {
    request.other_inputs.push_back(args.calib);
    calibration.emplace(args.calib);
  }
  const std::unique_ptr<Merge> method = make_merge(in, merge, calibration ? &*calibration : nullptr, compile_options.threads);
  request.merge = method.get();
  request.lambdas = merge.lambdas;
  request.recipe_point = recipe_point_of(in, merge, compile_options, args.calib);
  Json parameters = method->record();
  parameters["lambda"] = merge.lambdas.size() == 1 ? Json(merge.lambdas.front()) : Json(merge.lambdas);
  log_line("merging " + std::to_string(bank.modules().size()) + " modules of " + std::to_string(bank.size()) + " experts with " +
           args.method + " into " + args.output.out);
  CompileReport report;
  {
    ProgressBar bar("modules");
    report = compile(request, compile_options, [&bar](std::size_t done, std::size_t total) {
      throw_if_interrupted();
      bar.update(done, total);
    });
  }
  const ResourceUse use = clock.use();
  if (merge.method == MergeMethod::kSSR) {
    const Json summary = ssr_summary(report.modules);
    if (!summary["modules_without_tokens"].empty())
      log_line(std::to_string(summary["modules_without_tokens"].size()) + " modules had no calibration tokens: R = I (task arithmetic) there");
    const Json& e = summary["relative_output_error"];
    if (e.contains("ssr"))
      log_line("relative output error on the calibration data (lambda 1): ssr " + std::to_string(e["ssr"].get<double>()) + ", ta " +
               std::to_string(e["ta"].get<double>()) + ", wa " + std::to_string(e["wa"].get<double>()));
  }
  Json experts = Json::array();
  for (std::size_t i = 0; i < bank.size(); ++i)
    experts.push_back({{"name", bank.experts()[i].name()}, {"folder", bank.experts()[i].folder()}, {"modules", bank.modules_of(i).size()}});
  Json out = {{"command", "static"},
              {"inputs", {{"base", args.bank.base.empty() ? Json(nullptr) : Json(args.bank.base)}, {"experts", experts}}},
              {"method", args.method},
              {"parameters", parameters},
              {"outputs", report.to_json()},
              {"timings", {{"load_s", load_s}, {"compile_s", use.wall_s - load_s}, {"total_s", use.wall_s}, {"cpu_s", use.cpu_s}}},
              {"peak_rss_bytes", use.peak_rss_bytes}};
  if (merge.method == MergeMethod::kSSR) out["ssr"] = ssr_summary(report.modules);
  return out;
}

namespace {

int run_static(const StaticArgs& args, bool json) {
  const Json out = static_command(args);
  if (json) {
    std::printf("%s\n", out.dump(2).c_str());
    return kExitOk;
  }
  const Json& o = out["outputs"];
  const std::size_t variants = o["outputs"].size();
  std::printf("wrote %s%s: %zu merged tensors, %zu copied tensors (%zu whole shards) in %.2f s\n", args.output.out.c_str(),
              variants > 1 ? (" (" + std::to_string(variants) + " lambda values)").c_str() : "", o["merged_tensors"].get<std::size_t>(),
              o["copied_tensors"].get<std::size_t>(), o["copied_shards"].get<std::size_t>(), out["timings"]["total_s"].get<double>());
  return kExitOk;
}

}  // namespace

Command add_static(CLI::App& app) {
  auto* cmd = app.add_subcommand("static", "Merge every expert with a static operator and compile a checkpoint or an adapter");
  auto args = std::make_shared<StaticArgs>();
  cmd->add_option("--method", args->method, method_help("static") + " (`pwmerge methods` lists them with their parameters)")
      ->check(CLI::IsMember(merge_method_names("static")))->capture_default_str();
  cmd->add_option("--calib", args->calib,
                  "ssr: calibration file, raw inputs (calib.<module>.<expert>) or statistics from `pwmerge calib reduce`");
  cmd->add_option("--space", args->space, parameter_help("space") + "; " + default_help("space", "static"))
      ->check(CLI::IsMember(find_merge_parameter("space")->choices));
  // One flag per parameter the static methods take. Ranges, defaults per method and whether the
  // method takes the parameter at all are checked by the library against the registry (one
  // message, naming the flag).
  for (const auto& p : merge_parameters()) {
    if (p.name == "lambda" || p.name == "weights" || p.name == "space" || default_help(p.name, "static").empty()) continue;
    const std::string help = parameter_help(p.name) + "; " + default_help(p.name, "static");
    if (p.type == ParameterInfo::Type::kNumber) cmd->add_option(p.flag(), args->numbers[p.name], help);
    else if (p.type == ParameterInfo::Type::kInteger) cmd->add_option(p.flag(), args->seed, help);
    else cmd->add_option(p.flag(), args->choices[p.name], help)->check(CLI::IsMember(p.choices));
    PWM_ASSERT(p.type != ParameterInfo::Type::kInteger || p.name == "seed");
    if (p.type == ParameterInfo::Type::kChoice) {
      MergeOptions probe;  // every choice parameter has a MergeOptions field
      PWM_ASSERT(set_choice(probe, p.name, p.choices.front()));
    }
  }
  add_bank_options(cmd, args->bank, "Base checkpoint folder (required for --format checkpoint)");
  add_output_options(cmd, args->output, true);
  cmd->add_option("--lambda", args->lambda, parameter_help("lambda"))->capture_default_str();
  cmd->add_option("--weights", args->weights, parameter_help("weights"));
  auto json = std::make_shared<bool>(false);
  cmd->add_flag("--json", *json, "Print a JSON summary on stdout");
  return {cmd, [args, json] { return run_static(*args, *json); }};
}

}  // namespace pwmerge::cli
