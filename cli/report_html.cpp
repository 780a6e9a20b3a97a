// report.html: one self-contained page (inline CSS, SVG and a small sorting script; no fonts,
// scripts or images fetched from anywhere).
#include "report.h"

#include <pwmerge/operators.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>

namespace pwmerge::cli {
namespace {

std::string escape(const std::string& text) {
  std::string out;
  for (const char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string num(double v, int digits = 4) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, v);
  return buf;
}

std::string cell(const Json& v) {
  if (v.is_null()) return "";
  if (v.is_number()) return num(v.get<double>(), 5);
  if (v.is_string()) return escape(v.get<std::string>());
  return escape(v.dump());
}

// Blue for retention 1, white for 0, dark for above 1, grey for none.
std::string retention_colour(const Json& v) {
  if (!v.is_number()) return "#cccccc";
  const double x = std::clamp(v.get<double>(), 0.0, 1.5);
  const auto channel = [](double a, double b, double t) { return static_cast<int>(std::lround(a + (b - a) * t)); };
  int r, g, b;
  if (x <= 1) r = channel(255, 33, x), g = channel(255, 102, x), b = channel(255, 172, x);
  else r = channel(33, 8, (x - 1) * 2), g = channel(102, 29, (x - 1) * 2), b = channel(172, 88, (x - 1) * 2);
  char buf[16];
  std::snprintf(buf, sizeof buf, "#%02x%02x%02x", r, g, b);
  return buf;
}

std::string table(const Json& rows, const std::vector<std::string>& score_keys, const std::vector<std::string>& diagnostic_keys) {
  const std::vector<std::pair<std::string, std::string>> columns = {
      {"unit", "unit"}, {"method", "method"}, {"parameters_text", "parameters"}, {"lambda", "lambda"}, {"status", "status"},
      {"wall_s", "wall s"}, {"cpu_s", "CPU s"}, {"peak_rss_bytes", "peak RSS"}, {"output_bytes", "output bytes"},
      {"retention_mean", "retention (mean)"}, {"retention_min", "retention (min)"}, {"cosine_mean", "cosine (mean)"},
      {"relative_norm", "relative norm"}, {"output_error_mean", "output error (mean)"}};
  std::string html = "<table id=\"points\"><thead><tr>";
  for (const auto& [key, title] : columns) html += "<th>" + escape(title) + "</th>";
  for (const auto& k : score_keys) html += "<th>" + escape(k) + "</th>";
  for (const auto& k : diagnostic_keys) html += "<th>" + escape(k) + " (mean over modules)</th>";
  html += "</tr></thead><tbody>\n";
  for (const auto& r : rows) {
    html += "<tr class=\"point\">";
    for (const auto& [key, title] : columns) {
      const Json v = r.value(key, Json(nullptr));
      const bool bytes = key.size() > 6 && key.substr(key.size() - 6) == "_bytes" && v.is_number();
      const std::string shown = bytes ? num(v.get<double>() / 1e6, 4) + " MB" : cell(v);
      html += "<td" + std::string(v.is_number() ? " data-value=\"" + num(v.get<double>(), 17) + "\"" : "") + ">" + shown + "</td>";
    }
    for (const auto& [group, keys] : {std::pair<const char*, const std::vector<std::string>*>{"scores", &score_keys}, {"diagnostics", &diagnostic_keys}})
      for (const auto& k : *keys) {
        const Json v = r[group].value(k, Json(nullptr));
        html += "<td" + std::string(v.is_number() ? " data-value=\"" + num(v.get<double>(), 17) + "\"" : "") + ">" + cell(v) + "</td>";
      }
    html += "</tr>\n";
  }
  return html + "</tbody></table>\n";
}

std::string heatmap(const Json& rows) {
  std::vector<const Json*> points;
  for (const auto& r : rows)
    if (r.contains("retention")) points.push_back(&r);
  if (points.empty()) return "<p>No quality proxies were computed (set <code>evaluate: {proxies: true}</code>).</p>\n";
  const Json& experts = (*points.front())["experts"];
  const int cw = 28, ch = 22, left = 140, top = 150;
  const int width = left + cw * static_cast<int>(points.size()) + 10, height = top + ch * static_cast<int>(experts.size()) + 10;
  std::string svg = "<svg id=\"heatmap\" class=\"chart\" xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(width) + "\" height=\"" +
                    std::to_string(height) + "\">\n";
  for (std::size_t e = 0; e < experts.size(); ++e)
    svg += "<text x=\"" + std::to_string(left - 6) + "\" y=\"" + std::to_string(top + ch * static_cast<int>(e) + 15) +
           "\" text-anchor=\"end\">" + escape(experts[e].get<std::string>()) + "</text>\n";
  for (std::size_t p = 0; p < points.size(); ++p) {
    const Json& r = *points[p];
    const int x = left + cw * static_cast<int>(p);
    const std::string label = r["name"].get<std::string>() + " @" + number_text(r["lambda"].get<double>());
    svg += "<text transform=\"translate(" + std::to_string(x + 18) + "," + std::to_string(top - 6) + ") rotate(-60)\">" + escape(label) + "</text>\n";
    for (std::size_t e = 0; e < experts.size() && e < r["retention"].size(); ++e) {
      const Json& v = r["retention"][e];
      svg += "<rect x=\"" + std::to_string(x) + "\" y=\"" + std::to_string(top + ch * static_cast<int>(e)) + "\" width=\"" + std::to_string(cw - 2) +
             "\" height=\"" + std::to_string(ch - 2) + "\" fill=\"" + retention_colour(v) + "\"><title>" + escape(label) + ", " +
             escape(experts[e].get<std::string>()) + ": retention " + cell(v) + "</title></rect>\n";
    }
  }
  return svg + "</svg>\n";
}

// One chart per method: a line per unit through its lambda values.
std::string curves(const Json& rows, const std::string& score) {
  std::map<std::string, std::map<std::string, std::vector<std::pair<double, double>>>> by_method;  // method -> unit -> (lambda, y)
  for (const auto& r : rows) {
    const Json y = score.empty() ? r.value("retention_mean", Json(nullptr)) : r["scores"].value(score, Json(nullptr));
    if (y.is_number()) by_method[r["method"].get<std::string>()][r["name"].get<std::string>()].emplace_back(r["lambda"].get<double>(), y.get<double>());
  }
  if (by_method.empty()) return "<p>No scores to plot.</p>\n";
  static const char* colours[] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"};
  std::string html;
  for (const auto& [method, units] : by_method) {
    double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
    for (const auto& [unit, pts] : units)
      for (const auto& [x, y] : pts) x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
    if (x1 == x0) x0 -= 0.5, x1 += 0.5;
    if (y1 == y0) y0 -= 0.5, y1 += 0.5;
    const int w = 360, h = 220, l = 50, b = 30, t = 20;
    const auto px = [&](double x) { return l + (x - x0) / (x1 - x0) * (w - l - 10); };
    const auto py = [&](double y) { return t + (1 - (y - y0) / (y1 - y0)) * (h - t - b); };
    std::string svg = "<svg class=\"chart curve\" xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(w + 200) + "\" height=\"" +
                      std::to_string(h) + "\"><text x=\"" + std::to_string(l) + "\" y=\"14\">" + escape(method) + "</text>\n";
    svg += "<line x1=\"" + std::to_string(l) + "\" y1=\"" + std::to_string(h - b) + "\" x2=\"" + std::to_string(w - 10) + "\" y2=\"" +
           std::to_string(h - b) + "\" stroke=\"#444\"/><line x1=\"" + std::to_string(l) + "\" y1=\"" + std::to_string(t) + "\" x2=\"" +
           std::to_string(l) + "\" y2=\"" + std::to_string(h - b) + "\" stroke=\"#444\"/>\n";
    svg += "<text x=\"" + std::to_string(l) + "\" y=\"" + std::to_string(h - 8) + "\">" + num(x0) + "</text><text x=\"" + std::to_string(w - 10) +
           "\" y=\"" + std::to_string(h - 8) + "\" text-anchor=\"end\">lambda " + num(x1) + "</text>\n";
    svg += "<text x=\"" + std::to_string(l - 4) + "\" y=\"" + std::to_string(h - b) + "\" text-anchor=\"end\">" + num(y0) + "</text><text x=\"" +
           std::to_string(l - 4) + "\" y=\"" + std::to_string(t + 10) + "\" text-anchor=\"end\">" + num(y1) + "</text>\n";
    std::size_t k = 0;
    for (const auto& [unit, unsorted] : units) {
      auto pts = unsorted;
      std::sort(pts.begin(), pts.end());
      const char* colour = colours[k % 8];
      std::string line;
      for (const auto& [x, y] : pts) {
        line += num(px(x), 6) + "," + num(py(y), 6) + " ";
        svg += "<circle cx=\"" + num(px(x), 6) + "\" cy=\"" + num(py(y), 6) + "\" r=\"3\" fill=\"" + colour + "\"><title>" + escape(unit) + " lambda " +
               num(x) + ": " + num(y) + "</title></circle>\n";
      }
      svg += "<polyline fill=\"none\" stroke=\"" + std::string(colour) + "\" points=\"" + line + "\"/>\n";
      svg += "<text x=\"" + std::to_string(w + 5) + "\" y=\"" + std::to_string(t + 14 * static_cast<int>(k) + 10) + "\" fill=\"" + colour + "\">" +
             escape(unit) + "</text>\n";
      ++k;
    }
    html += svg + "</svg>\n";
  }
  return html;
}

// Horizontal bars of one number per unit.
std::string bars(const Json& rows, const std::string& key, const std::string& id, const std::string& unit, double scale) {
  std::vector<std::pair<std::string, double>> values;
  std::set<std::string> seen;
  for (const auto& r : rows)
    if (seen.insert(r["name"].get<std::string>()).second && r[key].is_number()) values.emplace_back(r["name"].get<std::string>(), r[key].get<double>() / scale);
  double top = 0;
  for (const auto& [name, v] : values) top = std::max(top, v);
  if (top <= 0) top = 1;
  const int left = 220, width = 320, row = 20;
  std::string svg = "<svg id=\"" + id + "\" class=\"chart\" xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(left + width + 90) +
                    "\" height=\"" + std::to_string(row * static_cast<int>(values.size()) + 10) + "\">\n";
  for (std::size_t i = 0; i < values.size(); ++i) {
    const int y = row * static_cast<int>(i) + 4;
    const double w = values[i].second / top * width;
    svg += "<text x=\"" + std::to_string(left - 6) + "\" y=\"" + std::to_string(y + 12) + "\" text-anchor=\"end\">" + escape(values[i].first) + "</text>";
    svg += "<rect x=\"" + std::to_string(left) + "\" y=\"" + std::to_string(y) + "\" width=\"" + num(w, 6) + "\" height=\"" + std::to_string(row - 6) +
           "\" fill=\"#4c78a8\"/><text x=\"" + num(left + w + 4, 6) + "\" y=\"" + std::to_string(y + 12) + "\">" + num(values[i].second) + " " + unit +
           "</text>\n";
  }
  return svg + "</svg>\n";
}

// Context-guided outputs: the confusion matrix of the label against the top-1 expert (episodes
// whose contexts carry labels) and the histogram of the selected set's size k.
std::string routing(const Json& rows) {
  std::vector<const Json*> routed;
  for (const auto& r : rows)
    if (r.contains("route")) routed.push_back(&r["route"]);
  if (routed.empty()) return "";
  std::set<std::string> names;
  std::map<std::pair<std::string, std::string>, std::size_t> confusion;
  std::map<std::size_t, std::size_t> k_histogram;
  std::size_t labelled = 0, correct = 0;
  for (const Json* r : routed) {
    k_histogram[(*r)["k"].get<std::size_t>()] += 1;
    if (!r->contains("label")) continue;
    const std::string label = (*r)["label"], top1 = (*r)["top1"];
    names.insert(label);
    names.insert(top1);
    confusion[{label, top1}] += 1;
    ++labelled;
    correct += label == top1 ? 1 : 0;
  }
  std::string html = "<h2>Routing</h2>\n<p>" + std::to_string(routed.size()) + " context-guided outputs";
  if (labelled) html += ", top-1 accuracy " + num(static_cast<double>(correct) / static_cast<double>(labelled)) + " over " + std::to_string(labelled) + " labelled episodes";
  html += ".</p>\n";
  if (labelled) {
    html += "<table id=\"confusion\"><thead><tr><th>label \\ top-1</th>";
    for (const auto& n : names) html += "<th>" + escape(n) + "</th>";
    html += "</tr></thead><tbody>\n";
    for (const auto& label : names) {
      html += "<tr><th>" + escape(label) + "</th>";
      for (const auto& top1 : names) {
        const auto it = confusion.find({label, top1});
        html += "<td>" + std::string(it == confusion.end() ? "" : std::to_string(it->second)) + "</td>";
      }
      html += "</tr>\n";
    }
    html += "</tbody></table>\n";
  }
  Json k_rows = Json::array();
  for (const auto& [k, n] : k_histogram) k_rows.push_back({{"name", "k = " + std::to_string(k)}, {"count", n}});
  return html + "<h3>Selected set size k</h3>\n" + bars(k_rows, "count", "k-histogram", "outputs", 1);
}

}  // namespace

std::string report_html(const Json& rows) {
  std::set<std::string> keys, diagnostics;
  for (const auto& r : rows) {
    for (const auto& [key, value] : r["scores"].items()) keys.insert(key);
    for (const auto& [key, value] : r["diagnostics"].items()) diagnostics.insert(key);
  }
  const std::vector<std::string> score_keys(keys.begin(), keys.end()), diagnostic_keys(diagnostics.begin(), diagnostics.end());
  std::string html =
      "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>pwmerge report</title>\n<style>\n"
      "body{font-family:sans-serif;margin:24px;color:#222}table{border-collapse:collapse;font-size:13px}"
      "th,td{border:1px solid #ccc;padding:3px 6px;text-align:right}th{background:#eee;cursor:pointer}"
      "td:nth-child(2),td:nth-child(3),td:nth-child(5){text-align:left}svg text{font-size:11px}h2{margin-top:28px}\n"
      "</style></head><body>\n<h1>pwmerge report</h1>\n<p>" +
      std::to_string(rows.size()) +
      " outputs. Retention = &lt;dW, dW_t&gt; / ||dW_t||&sup2; per expert, cosine = &lt;dW, dW_t&gt; / (||dW|| ||dW_t||), relative norm = "
      "||dW|| / mean_t ||dW_t||, over the whole model. Peak RSS is the pwmerge process's peak when the unit finished. Click a column to sort.</p>\n"
      "<h2>Outputs</h2>\n" +
      table(rows, score_keys, diagnostic_keys) + "<h2>Retention per expert</h2>\n" + heatmap(rows) + "<h2>Mean retention against lambda</h2>\n" + curves(rows, "");
  for (const auto& k : score_keys) html += "<h2>" + escape(k) + " against lambda</h2>\n" + curves(rows, k);
  html += routing(rows);
  html += "<h2>Wall time per unit</h2>\n" + bars(rows, "wall_s", "time-bars", "s", 1) + "<h2>Peak RSS</h2>\n" +
          bars(rows, "peak_rss_bytes", "memory-bars", "MB", 1e6);
  html +=
      "<script>\n"
      "document.querySelectorAll('#points th').forEach(function(th, col){th.addEventListener('click', function(){\n"
      "  var body = document.querySelector('#points tbody'); var rows = Array.prototype.slice.call(body.rows);\n"
      "  var up = th.getAttribute('data-up') !== '1'; th.setAttribute('data-up', up ? '1' : '0');\n"
      "  rows.sort(function(a, b){ var x = a.cells[col], y = b.cells[col];\n"
      "    var u = x.getAttribute('data-value'), v = y.getAttribute('data-value');\n"
      "    var r = (u !== null && v !== null) ? parseFloat(u) - parseFloat(v) : x.textContent.localeCompare(y.textContent);\n"
      "    return up ? r : -r; });\n"
      "  rows.forEach(function(r){ body.appendChild(r); }); }); });\n"
      "</script>\n</body></html>\n";
  return html;
}

}  // namespace pwmerge::cli
