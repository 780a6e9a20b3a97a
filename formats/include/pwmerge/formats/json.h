// pwmerge/formats/json.h — strict JSON parsing for every file pwmerge reads.
//
// Contract
//  * parse_json_strict() accepts exactly one JSON value with optional surrounding whitespace and
//    throws pwmerge::Error (kFormat, naming `source`) on invalid UTF-8, syntax errors, nesting
//    deeper than limits::kMaxJsonDepth, or a key repeated inside one object (the JSON RFC leaves
//    duplicates undefined; pwmerge refuses them rather than silently keeping one).
//  * Objects keep their key order (ordered_json): first-match-wins rules such as PEFT's
//    rank_pattern depend on it.
//  * Integers stay integers: nlohmann stores them as int64/uint64, never through double.
//    json_uint() accepts only a non-negative integer token and reports the field otherwise.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace pwmerge {

using Json = nlohmann::ordered_json;

Json parse_json_strict(std::string_view text, const std::string& source);
// Reads and parses a JSON side file (size capped by limits::kMaxJsonFileBytes).
Json read_json_file(const std::string& path);

// Field accessors that throw kConfig/kFormat errors naming `source` and `field`.
std::uint64_t json_uint(const Json& value, const std::string& source, const std::string& field);
double json_number(const Json& value, const std::string& source, const std::string& field);
const std::string& json_string(const Json& value, const std::string& source, const std::string& field);

// True when every byte sequence in `text` is well-formed UTF-8 (no overlongs, no surrogates).
bool is_valid_utf8(std::string_view text);

}  // namespace pwmerge
