// README.md of a merged output: a model card in the Hugging Face convention (YAML front
// matter, then Markdown), as mergekit and PEFT write one beside what they save.
//
//   ---
//   base_model: <Hub id, or the base folder's name>     (omitted without a base)
//   library_name: transformers | peft                    (checkpoint | adapter)
//   tags: [merge, lora, pwmerge, <method>]
//   ---
//   the method and its parameters, lambda, the experts with the sha256 of their weights, the
//   method's reference, the frozen-interface proof, how to re-run it.
//
// Deterministic: a function of the manifest's fields (never of time or host).
#pragma once

#include <pwmerge/manifest.h>

#include <string>

namespace pwmerge::detail {

inline constexpr std::string_view kModelCardName = "README.md";

// `manifest` is complete but for its outputs (the card is one of them).
std::string model_card(const Manifest& manifest, const std::string& base_model);

}  // namespace pwmerge::detail
