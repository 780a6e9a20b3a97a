#include "report.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/operators.h>

#include <algorithm>
#include <filesystem>
#include <set>

namespace pwmerge::cli {
namespace fs = std::filesystem;
namespace {

// The merge's own parameters, as a readable "density=0.2 sign_method=mass" and as an object.
Json parameters_of(const InputJson& merge) {
  Json out = Json::object();
  for (const auto& [key, value] : merge.items())
    if (key != "method" && key != "experts" && key != "lambda" && key != "rng" && key != "calibration" && !value.is_null() && !value.is_array())
      out[key] = Json(value);
  return out;
}

std::string parameters_text(const Json& parameters) {
  std::string text;
  for (const auto& [key, value] : parameters.items())
    text += (text.empty() ? "" : " ") + key + "=" + (value.is_string() ? value.get<std::string>() : value.is_number() ? number_text(value.get<double>()) : value.dump());
  return text;
}

// mean and min of the non-null entries of a list
std::pair<Json, Json> mean_min(const Json& values) {
  double sum = 0, min = 0;
  std::size_t n = 0;
  for (const auto& v : values)
    if (v.is_number()) {
      const double x = v.get<double>();
      min = n == 0 ? x : std::min(min, x);
      sum += x;
      ++n;
    }
  if (n == 0) return {nullptr, nullptr};
  return {sum / static_cast<double>(n), min};
}

std::string csv_field(const std::string& text) {
  if (text.find_first_of(",\"\n") == std::string::npos) return text;
  std::string quoted = "\"";
  for (const char c : text) quoted += c == '"' ? std::string("\"\"") : std::string(1, c);
  return quoted + "\"";
}

std::string csv_value(const Json& v) {
  if (v.is_null()) return "";
  if (v.is_string()) return csv_field(v.get<std::string>());
  if (v.is_number_float()) return number_text(v.get<double>());
  return v.dump();
}

}  // namespace

Json gather_report_rows(const std::string& dir) {
  const fs::path results = fs::path(dir) / kResultsFolder;
  std::error_code ec;
  if (!fs::is_directory(results, ec))
    throw_error(ErrorCategory::kUsage, results.string(), "no results folder: is this a recipe's output.dir written by `pwmerge run`?");
  std::vector<InputJson> units;
  for (const auto& entry : fs::directory_iterator(results)) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_regular_file() || name.size() < 6 || name.substr(name.size() - 5) != ".json" || name.find(".hook.") != std::string::npos ||
        name.front() == '.')
      continue;
    units.push_back(read_json_file(entry.path().string()));
  }
  const auto unit_of = [](const InputJson& u) { return json_uint(u.at("unit"), "results", "unit"); };
  std::sort(units.begin(), units.end(), [&](const InputJson& a, const InputJson& b) { return unit_of(a) < unit_of(b); });
  Json rows = Json::array();
  for (const auto& u : units) {
    const Json parameters = parameters_of(u.at("merge"));
    for (const auto& p : u.at("points")) {
      Json row = {{"unit", unit_of(u)},
                  {"name", Json(u.at("name"))},
                  {"method", Json(u.at("method"))},
                  {"parameters", parameters},
                  {"parameters_text", parameters_text(parameters)},
                  {"lambda", Json(p.at("lambda"))},
                  {"folder", Json(p.at("folder"))},
                  {"status", Json(p.at("status"))},
                  {"wall_s", Json(u.at("timings").at("wall_s"))},
                  {"cpu_s", Json(u.at("timings").at("cpu_s"))},
                  {"peak_rss_bytes", Json(u.at("timings").at("peak_rss_bytes"))},
                  {"output_bytes", Json(u.at("output_bytes"))}};
      if (p.contains("problem")) row["problem"] = Json(p.at("problem"));
      if (p.contains("proxies")) {
        const InputJson& x = p.at("proxies");
        const auto [mean, min] = mean_min(Json(x.at("retention")));
        row["retention_mean"] = mean;
        row["retention_min"] = min;
        row["cosine_mean"] = mean_min(Json(x.at("cosine"))).first;
        row["relative_norm"] = Json(x.at("relative_norm"));
        if (x.contains("output_error")) {
          row["output_error_mean"] = mean_min(Json(x.at("output_error"))).first;
          row["output_error"] = Json(x.at("output_error"));
        }
        row["experts"] = Json(x.at("experts"));
        row["retention"] = Json(x.at("retention"));
      }
      row["scores"] = p.contains("scores") ? Json(p.at("scores")) : Json::object();
      row["diagnostics"] = u.contains("diagnostics") ? Json(u.at("diagnostics")) : Json::object();
      if (u.contains("route")) row["route"] = Json(u.at("route"));
      rows.push_back(std::move(row));
    }
  }
  return rows;
}

std::size_t write_report(const std::string& dir) {
  const Json rows = gather_report_rows(dir);
  std::set<std::string> score_keys, diagnostic_keys;
  for (const auto& r : rows) {
    for (const auto& [key, value] : r["scores"].items()) score_keys.insert(key);
    for (const auto& [key, value] : r["diagnostics"].items()) diagnostic_keys.insert(key);
  }
  const std::vector<std::string> columns = {"unit", "name", "method", "parameters_text", "lambda", "folder", "status", "wall_s", "cpu_s",
                                            "peak_rss_bytes", "output_bytes", "retention_mean", "retention_min", "cosine_mean", "relative_norm",
                                            "output_error_mean"};
  std::string csv;
  for (const auto& c : columns) csv += (csv.empty() ? "" : ",") + std::string(c == "parameters_text" ? "parameters" : c);
  for (const auto& k : score_keys) csv += "," + csv_field("score." + k);
  for (const auto& k : diagnostic_keys) csv += "," + csv_field("diagnostic." + k);
  csv += "\n";
  for (const auto& r : rows) {
    std::string line;
    for (std::size_t i = 0; i < columns.size(); ++i) line += (i ? "," : "") + csv_value(r.value(columns[i], Json(nullptr)));
    for (const auto& k : score_keys) line += "," + csv_value(r["scores"].value(k, Json(nullptr)));
    for (const auto& k : diagnostic_keys) line += "," + csv_value(r["diagnostics"].value(k, Json(nullptr)));
    csv += line + "\n";
  }
  replace_text_file((fs::path(dir) / "report.json").string(), Json({{"rows", rows}}).dump(2) + "\n");
  replace_text_file((fs::path(dir) / "report.csv").string(), csv);
  replace_text_file((fs::path(dir) / "report.html").string(), report_html(rows));
  return rows.size();
}

}  // namespace pwmerge::cli
