// pwmerge/formats/hf_cache.h — models named by Hugging Face Hub id, found offline in the local
// Hugging Face cache, as transformers finds them with HF_HUB_OFFLINE=1. pwmerge never downloads.
//
// Cache layout (huggingface_hub file_download.py): CACHE/models--<org>--<name>/
//   refs/<revision>          a file holding the commit hash the revision points at ("main" ...)
//   snapshots/<commit>/...   the repository's files, each a symbolic link to ../../blobs/<sha>
//   blobs/<sha>              the file contents
// CACHE is $HF_HUB_CACHE, else $HF_HOME/hub, else $XDG_CACHE_HOME/huggingface/hub, else
// ~/.cache/huggingface/hub (huggingface_hub constants.py).
//
// Contract
//  * parse_hub_id() accepts "org/name" and "org/name@revision" (org and name of letters,
//    digits, '.', '_', '-'; a revision of those and '/', never ".."), else nullopt.
//  * resolve_model_path() returns `spec` itself when it names an existing file or folder (a
//    local path always wins, as in transformers); otherwise, when it parses as a Hub id, the
//    snapshot folder of that revision (default "main"; a 40-hex commit may be named directly).
//    A Hub id not in the cache is a kIo error naming the cache folder and the command that
//    downloads it. Anything else is returned unchanged, for the caller's own "not found" error.
#pragma once

#include <optional>
#include <string>

namespace pwmerge {

struct HubId {
  std::string repo;      // org/name
  std::string revision;  // "main" unless given
};

std::optional<HubId> parse_hub_id(const std::string& spec);
std::string hub_cache_dir();
// The snapshot folder of `id` in `cache` (kIo naming what to download when absent).
std::string resolve_hub_snapshot(const HubId& id, const std::string& cache);
std::string resolve_model_path(const std::string& spec);

}  // namespace pwmerge
