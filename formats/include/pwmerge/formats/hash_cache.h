// pwmerge/formats/hash_cache.h — an opt-in cache of input files' sha256 digests, so that a CI
// job compiling against the same multi-GB base many times reads it for its digest once.
//
// Contract:
//  * HashCache(dir) keeps one entry per file in the folder DIR, DIR/<device>-<inode>.json. DIR
//    is created (mode 0700) if missing; a DIR that cannot be created or is not a folder is a
//    kIo Error naming it.
//  * digest(path) opens the file read-only and returns its sha256. The digest comes from the
//    entry only when the entry names the open file's device and inode and records its size,
//    mtime and ctime (nanoseconds) as they are now. ctime cannot be set from user space, so a
//    rewrite that restores the size and the mtime still misses.
//  * Otherwise the file is read whole, and an entry is written when the file's status did not
//    change while it was read and its mtime and ctime are more than two seconds old (file
//    timestamps tick coarsely: a file written in the same tick after it was read would look
//    unchanged). Entries are written to a temporary file and renamed into place, so processes
//    sharing DIR never read half of one; the last writer wins.
//  * An unreadable or malformed entry is a miss and is rewritten: the cache can cost a read,
//    never an error. Failing to write an entry is a kIo Error (the user asked for the cache).
//  * Trust: whoever can write to DIR can make pwmerge record a wrong input digest. Only inputs
//    go through the cache (outputs are hashed as they are written), the manifest names every
//    digest that came from it, and `verify --recompute` reads every file again.
//  * Thread-safe: digest() touches nothing but the file system.
#pragma once

#include <string>

namespace pwmerge {

class HashCache {
 public:
  explicit HashCache(std::string dir);

  struct Digest {
    std::string sha256;
    bool from_cache = false;
  };
  Digest digest(const std::string& path) const;
  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
};

}  // namespace pwmerge
