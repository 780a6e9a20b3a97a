// pwmerge/formats/folder.h — the files of a folder, by the folder's own names.
//
// Contract
//  * regular_files_below() lists every regular file below `folder` (symbolic links followed,
//    to files and to folders) as sorted relative paths with '/' separators. The names are the
//    folder's own, never a link's target: in a Hugging Face cache snapshot every file is a
//    link into ../../blobs/, and an output that mirrors the snapshot must use its names.
#pragma once

#include <string>
#include <vector>

namespace pwmerge {

std::vector<std::string> regular_files_below(const std::string& folder);

}  // namespace pwmerge
