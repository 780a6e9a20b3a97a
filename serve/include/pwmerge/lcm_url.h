// pwmerge/lcm_url.h — which LCM URLs `pwmerge serve` accepts.
//
// LCM falls back to UDP multicast (udpm) for an empty URL, and udpm reaches every host on the
// network segment; a routing service must never do that by accident. So only explicit URLs of
// three providers are accepted:
//   memq://                        in-process queue (tests, embedding)
//   file:///path?mode=r|w[&speed=S][&start_timestamp=US]   an LCM log: read (the default
//                                  mode) replays it, w writes one; speed=0 replays without delays
//   tcpq://127.0.0.1[:PORT]        a tcpq hub on this host (localhost also accepted)
//
// Contract
//  * parse() refuses (false plus a message naming the URL and the rule) an empty URL, one with
//    no "provider://", any other provider (udpm included), a file URL with no path, a mode
//    other than r / w, an option given twice (pwmerge and LCM would read different ones) or
//    one LCM's file provider does not know, options on memq or tcpq, memq with an address, tcpq to any host but 127.0.0.1 / localhost or with
//    a port that is not 1..65535.
//  * Nothing here opens a connection.
#pragma once

#include <string>

namespace pwmerge {

struct LcmUrl {
  std::string url;       // as given
  std::string provider;  // memq, file or tcpq
  std::string address;   // file: the path; tcpq: host[:port]; memq: empty
  char file_mode = 'r';  // file only

  // A URL the service can subscribe on / publish on (a file log only in mode r / w).
  bool readable() const { return provider != "file" || file_mode == 'r'; }
  bool writable() const { return provider != "file" || file_mode == 'w'; }
  // A log being replayed: the end of the log ends the input.
  bool replay() const { return provider == "file" && file_mode == 'r'; }

  static bool parse(const std::string& url, LcmUrl* out, std::string* error);
};

}  // namespace pwmerge
