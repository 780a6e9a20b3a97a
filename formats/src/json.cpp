#include <pwmerge/formats/json.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/mapped_file.h>

#include <set>
#include <vector>

namespace pwmerge {

bool is_valid_utf8(std::string_view text) {
  const auto* s = reinterpret_cast<const unsigned char*>(text.data());
  const std::size_t n = text.size();
  std::size_t i = 0;
  while (i < n) {
    const unsigned char c = s[i];
    if (c < 0x80) { ++i; continue; }
    std::size_t len;
    std::uint32_t cp;
    if ((c & 0xE0) == 0xC0) { len = 2; cp = c & 0x1F; }
    else if ((c & 0xF0) == 0xE0) { len = 3; cp = c & 0x0F; }
    else if ((c & 0xF8) == 0xF0) { len = 4; cp = c & 0x07; }
    else return false;
    if (i + len > n) return false;
    for (std::size_t k = 1; k < len; ++k) {
      if ((s[i + k] & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (s[i + k] & 0x3F);
    }
    static constexpr std::uint32_t kMin[5] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < kMin[len] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += len;
  }
  return true;
}

Json parse_json_strict(std::string_view text, const std::string& source) {
  if (!is_valid_utf8(text)) throw_error(ErrorCategory::kFormat, source, "JSON is not valid UTF-8");
  // A raw NUL is never valid JSON, but nlohmann's lexer takes it for the end of input and would
  // silently ignore everything after it.
  if (const auto nul = text.find('\0'); nul != std::string_view::npos)
    throw_error(ErrorCategory::kFormat, source, "invalid JSON: NUL byte at offset " + std::to_string(nul));
  // Track the keys of each open object to refuse duplicates, and the depth to bound recursion.
  std::vector<std::set<std::string>> open_objects;
  std::size_t depth = 0;
  std::string duplicate;
  bool too_deep = false;
  auto callback = [&](int, Json::parse_event_t event, Json& parsed) {
    switch (event) {
      case Json::parse_event_t::object_start:
        open_objects.emplace_back();
        [[fallthrough]];
      case Json::parse_event_t::array_start:
        if (++depth > limits::kMaxJsonDepth) too_deep = true;
        break;
      case Json::parse_event_t::object_end:
        if (!open_objects.empty()) open_objects.pop_back();
        [[fallthrough]];
      case Json::parse_event_t::array_end:
        --depth;
        break;
      case Json::parse_event_t::key:
        if (!open_objects.empty() && !open_objects.back().insert(parsed.get<std::string>()).second &&
            duplicate.empty())
          duplicate = parsed.get<std::string>();
        break;
      case Json::parse_event_t::value:
        break;
    }
    return !too_deep;
  };
  Json result;
  try {
    result = Json::parse(text.begin(), text.end(), callback, /*allow_exceptions=*/true,
                         /*ignore_comments=*/false);
  } catch (const nlohmann::json::exception& e) {
    if (too_deep)
      throw_error(ErrorCategory::kFormat, source,
                  "JSON nests deeper than " + std::to_string(limits::kMaxJsonDepth) + " levels");
    throw_error(ErrorCategory::kFormat, source, std::string("invalid JSON: ") + e.what());
  }
  if (too_deep)
    throw_error(ErrorCategory::kFormat, source,
                "JSON nests deeper than " + std::to_string(limits::kMaxJsonDepth) + " levels");
  if (!duplicate.empty())
    throw_error(ErrorCategory::kFormat, source, "JSON object repeats the key '" + duplicate + "'");
  return result;
}

Json read_json_file(const std::string& path) {
  return parse_json_strict(read_small_file(path, limits::kMaxJsonFileBytes), path);
}

std::uint64_t json_uint(const Json& value, const std::string& source, const std::string& field) {
  if (!value.is_number_unsigned() && !(value.is_number_integer() && value.get<std::int64_t>() >= 0))
    throw_error(ErrorCategory::kFormat, source,
                "field '" + field + "' must be a non-negative integer, got " + value.dump());
  return value.get<std::uint64_t>();
}

double json_number(const Json& value, const std::string& source, const std::string& field) {
  if (!value.is_number())
    throw_error(ErrorCategory::kFormat, source, "field '" + field + "' must be a number, got " + value.dump());
  return value.get<double>();
}

const std::string& json_string(const Json& value, const std::string& source, const std::string& field) {
  if (!value.is_string())
    throw_error(ErrorCategory::kFormat, source, "field '" + field + "' must be a string, got " + value.dump());
  return value.get_ref<const std::string&>();
}

}  // namespace pwmerge
