#include <pwmerge/formats/folder.h>

#include <algorithm>
#include <filesystem>

namespace pwmerge {
namespace fs = std::filesystem;

std::vector<std::string> regular_files_below(const std::string& folder) {
  // Relative to the path as iterated, so "base", "base/" and "./base" give the same names.
  fs::path root = fs::path(folder).lexically_normal();
  if (!root.has_filename() && root.has_parent_path()) root = root.parent_path();
  std::vector<std::string> out;
  for (const auto& entry : fs::recursive_directory_iterator(root, fs::directory_options::follow_directory_symlink))
    if (entry.is_regular_file()) out.push_back(entry.path().lexically_relative(root).generic_string());
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace pwmerge
