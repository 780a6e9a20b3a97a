// The benchmark report of a recipe's output folder: every unit's results file
// (DIR/results/<unit>.json, written by `pwmerge run`, by any process or shard) gathered into
// DIR/report.json, DIR/report.csv and one self-contained DIR/report.html (inline SVG and
// script, nothing fetched).
#pragma once

#include <pwmerge/formats/json.h>

#include <string>

namespace pwmerge::cli {

inline constexpr const char* kResultsFolder = "results";

// One row per written output (unit x lambda), in unit order then lambda order.
Json gather_report_rows(const std::string& dir);

// Writes the three report files atomically; returns the number of rows.
std::size_t write_report(const std::string& dir);

// The HTML page for `rows` (report_html.cpp).
std::string report_html(const Json& rows);

}  // namespace pwmerge::cli
