#include <pwmerge/lcm_url.h>

#include <charconv>
#include <string_view>

namespace pwmerge {
namespace {

bool fail(std::string* error, const std::string& url, const std::string& why) {
  *error = "LCM URL \"" + url + "\" " + why +
           "; use memq://, file:///PATH?mode=r|w or tcpq://127.0.0.1:PORT (the default multicast provider is never used)";
  return false;
}

// The value of `key` in a "k=v&k=v" query, or "" when absent.
std::string query_value(std::string_view query, std::string_view key) {
  while (!query.empty()) {
    const auto amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    const auto eq = item.find('=');
    if (item.substr(0, eq) == key) return std::string(eq == std::string_view::npos ? std::string_view() : item.substr(eq + 1));
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return "";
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

  if (parsed.provider == "memq") {
    if (!parsed.address.empty()) return fail(error, url, "has an address; memq takes none");
  } else if (parsed.provider == "file") {
    if (parsed.address.empty()) return fail(error, url, "names no log file");
    const std::string mode = query_value(query, "mode");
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
