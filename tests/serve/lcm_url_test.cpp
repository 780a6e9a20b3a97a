// Which LCM URLs the service accepts: explicit, and never a provider that leaves the host.
#include <pwmerge/lcm_url.h>

#include <gtest/gtest.h>

namespace pwmerge {
namespace {

TEST(LcmUrl, AcceptsTheThreeLocalProviders) {
  LcmUrl url;
  std::string error;
  ASSERT_TRUE(LcmUrl::parse("memq://", &url, &error)) << error;
  EXPECT_EQ(url.provider, "memq");
  EXPECT_TRUE(url.readable() && url.writable() && !url.replay());

  ASSERT_TRUE(LcmUrl::parse("file:///tmp/in.log?speed=0&mode=r", &url, &error)) << error;
  EXPECT_EQ(url.provider, "file");
  EXPECT_EQ(url.address, "/tmp/in.log");
  EXPECT_TRUE(url.readable() && !url.writable() && url.replay());
  ASSERT_TRUE(LcmUrl::parse("file:///tmp/in.log", &url, &error)) << error;  // LCM's default mode: read
  EXPECT_TRUE(url.replay());
  ASSERT_TRUE(LcmUrl::parse("file:///tmp/in.log?mode=r&speed=0.5&start_timestamp=1700000000000000", &url, &error)) << error;
  ASSERT_TRUE(LcmUrl::parse("file:///tmp/out.log?mode=w", &url, &error)) << error;
  EXPECT_TRUE(!url.readable() && url.writable() && !url.replay());

  ASSERT_TRUE(LcmUrl::parse("tcpq://127.0.0.1:7700", &url, &error)) << error;
  EXPECT_EQ(url.address, "127.0.0.1:7700");
  EXPECT_TRUE(LcmUrl::parse("tcpq://localhost", &url, &error)) << error;
}

TEST(LcmUrl, RefusesEverythingElseNamingTheRule) {
  struct Case {
    const char* url;
    const char* expected;
  };
  for (const Case& c : {Case{"", "is empty"}, Case{"udpm://239.255.76.67:7667?ttl=0", "\"udpm\""}, Case{"udpm://", "\"udpm\""},
                        Case{"UDPM://", "\"UDPM\""}, Case{"PWMERGE_CONTEXT", "names no provider"}, Case{"://", "names no provider"},
                        Case{"memq", "names no provider"}, Case{"memq://x", "memq takes none"}, Case{"file://", "names no log file"},
                        Case{"file://?mode=r", "names no log file"}, Case{"file:///a?mode=a", "mode=a"},
                        Case{"tcpq://", "only allowed to 127.0.0.1"}, Case{"tcpq://192.168.1.5:7700", "only allowed to 127.0.0.1"},
                        Case{"tcpq://127.0.0.1.evil.com:7700", "only allowed to 127.0.0.1"}, Case{"tcpq://127.0.0.1:0", "port"},
                        Case{"tcpq://127.0.0.1:70000", "port"}, Case{"tcpq://127.0.0.1:", "port"}, Case{"tcpq://127.0.0.1:77x", "port"},
                        Case{"mpudpm://", "not allowed"},
                        // pwmerge would read the first mode, LCM the last: the log would be truncated.
                        Case{"file:///a?mode=r&mode=w", "\"mode\" twice"}, Case{"file:///a?mode=r&sped=0", "unknown option \"sped\""},
                        Case{"file:///a?speed=fast", "speed=fast"}, Case{"file:///a?start_timestamp=-1", "start_timestamp=-1"},
                        Case{"memq://?x=1", "memq takes none"}, Case{"tcpq://127.0.0.1:7700?x=1", "tcpq takes none"}}) {
    LcmUrl url;
    std::string error;
    EXPECT_FALSE(LcmUrl::parse(c.url, &url, &error)) << c.url;
    EXPECT_NE(error.find(c.expected), std::string::npos) << c.url << ": " << error;
    EXPECT_NE(error.find("multicast provider is never used"), std::string::npos) << error;
  }
}

}  // namespace
}  // namespace pwmerge
