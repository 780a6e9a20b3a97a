#include <pwmerge/lcm_url.h>

#include <algorithm>
#include <charconv>
#include <initializer_list>
#include <map>
#include <string_view>

namespace pwmerge {
namespace {

bool fail(std::string* error, const std::string& url, const std::string& why) {
  *error = "LCM URL \"" + url + "\" " + why +
           "; use memq://, file:///PATH?mode=r|w or tcpq://127.0.0.1:PORT (the default multicast provider is never used)";
  return false;
}

// The query's "k=v&k=v" items, refusing a key given twice (pwmerge would read one, LCM another)
// and any key not in `allowed` (LCM ignores what it does not know, silently).
bool parse_query(std::string_view query, std::initializer_list<std::string_view> allowed, std::map<std::string, std::string>* items,
                 const std::string& url, std::string* error) {
  while (!query.empty()) {
    const auto amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    const auto eq = item.find('=');
    const std::string key(item.substr(0, eq));
    const std::string value(eq == std::string_view::npos ? std::string_view() : item.substr(eq + 1));
    if (std::find(allowed.begin(), allowed.end(), key) == allowed.end()) return fail(error, url, "has an unknown option \"" + key + "\"");
    if (!items->emplace(key, value).second) return fail(error, url, "gives the option \"" + key + "\" twice");
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return true;
}

bool is_number(const std::string& text, bool integer) {
  if (text.empty()) return false;
  double value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  return ec == std::errc() && end == text.data() + text.size() && value >= 0 && (!integer || text.find_first_not_of("0123456789") == std::string::npos);
}

}  // namespace

bool LcmUrl::parse(const std::string& url, LcmUrl* out, std::string* error) {
  if (url.empty()) return fail(error, url, "is empty (LCM would fall back to UDP multicast)");
  const auto sep = url.find("://");
  if (sep == std::string::npos || sep == 0) return fail(error, url, "names no provider");
  LcmUrl parsed;
  parsed.url = url;
  parsed.provider = url.substr(0, sep);
  const std::string_view rest = std::string_view(url).substr(sep + 3);
  const auto q = rest.find('?');
  parsed.address = std::string(rest.substr(0, q));
  const std::string_view query = q == std::string_view::npos ? std::string_view() : rest.substr(q + 1);

  if (parsed.provider != "memq" && parsed.provider != "file" && parsed.provider != "tcpq")
    return fail(error, url, "uses provider \"" + parsed.provider + "\", which is not allowed");
  std::map<std::string, std::string> options;
  if (parsed.provider == "file") {
    // LCM 1.3.1's file provider reads mode, speed and start_timestamp.
    if (!parse_query(query, {"mode", "speed", "start_timestamp"}, &options, url, error)) return false;
    if (options.count("speed") && !is_number(options["speed"], false)) return fail(error, url, "has speed=" + options["speed"] + "; expected a number >= 0");
    if (options.count("start_timestamp") && !is_number(options["start_timestamp"], true))
      return fail(error, url, "has start_timestamp=" + options["start_timestamp"] + "; expected microseconds");
  } else if (q != std::string_view::npos) {
    return fail(error, url, "has options; " + parsed.provider + " takes none");
  }
  if (parsed.provider == "memq") {
    if (!parsed.address.empty()) return fail(error, url, "has an address; memq takes none");
  } else if (parsed.provider == "file") {
    if (parsed.address.empty()) return fail(error, url, "names no log file");
    const std::string mode = options.count("mode") ? options["mode"] : "";
    if (mode.empty() || mode == "r") parsed.file_mode = 'r';
    else if (mode == "w") parsed.file_mode = 'w';
    else return fail(error, url, "has mode=" + mode + "; a log is read (r) or written (w)");
  } else if (parsed.provider == "tcpq") {
    const auto colon = parsed.address.rfind(':');
    const std::string host = parsed.address.substr(0, colon);
    if (host != "127.0.0.1" && host != "localhost") return fail(error, url, "leaves this host; tcpq is only allowed to 127.0.0.1 or localhost");
    if (colon != std::string::npos) {
      const std::string_view port = std::string_view(parsed.address).substr(colon + 1);
      unsigned value = 0;
      const auto [end, ec] = std::from_chars(port.data(), port.data() + port.size(), value);
      if (port.empty() || ec != std::errc() || end != port.data() + port.size() || value == 0 || value > 65535)
        return fail(error, url, "has port \"" + std::string(port) + "\"; expected 1..65535");
    }
  } else {
    return fail(error, url, "uses provider \"" + parsed.provider + "\", which is not allowed");
  }
  *out = std::move(parsed);
  return true;
}

}  // namespace pwmerge
