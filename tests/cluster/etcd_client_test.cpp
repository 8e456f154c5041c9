// EtcdClient against a real etcd: leases, ranges, the claim and release transactions, etcd's
// own errors, failover over endpoints and the per-request timeout.
#include "aemc/cluster/etcd_client.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include "aemc/test/etcd_server.h"

namespace aemc::cluster {
namespace {

using std::chrono::milliseconds;

// A loopback port that accepts TCP connections (kernel backlog) but never answers.
class SilentListener {
 public:
  SilentListener() {
    fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof(a);
    if (fd_ < 0 || ::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0 ||
        ::listen(fd_, 16) != 0 || ::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
      throw std::runtime_error("SilentListener: cannot listen");
    }
    port_ = ntohs(a.sin_port);
  }
  ~SilentListener() { ::close(fd_); }
  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }

 private:
  int fd_ = -1;
  int port_ = 0;
};

std::string DeadEndpoint() {
  return "http://127.0.0.1:" + std::to_string(test::FreeLoopbackPort());
}

class EtcdClientTest : public ::testing::Test {
 protected:
  void SetUp() override { etcd_.Start(); }
  EtcdClient Client(std::vector<std::string> endpoints) {
    EtcdOptions o;
    o.endpoints = std::move(endpoints);
    o.request_timeout = milliseconds(500);
    return EtcdClient(o);
  }
  test::EtcdServer etcd_{AEMC_ETCD_EXE};
};

TEST_F(EtcdClientTest, LeaseLifecycle) {
  auto c = Client({etcd_.endpoint()});
  const auto lease = c.GrantLease(5);
  ASSERT_TRUE(lease.ok()) << lease.error;
  EXPECT_NE(lease->id, 0);
  EXPECT_EQ(lease->ttl_s, 5);
  const auto ka = c.KeepAlive(lease->id);
  ASSERT_TRUE(ka.ok()) << ka.error;
  EXPECT_EQ(*ka, 5);
  const auto ttl = c.TimeToLive(lease->id);
  ASSERT_TRUE(ttl.ok()) << ttl.error;
  EXPECT_GE(*ttl, 0);
  EXPECT_LE(*ttl, 5);
  const auto revoked = c.RevokeLease(lease->id);
  ASSERT_TRUE(revoked.ok()) << revoked.error;
  EXPECT_TRUE(*revoked);
  // Gone: keep-alive says TTL 0, time-to-live -1, a second revoke "not found".
  EXPECT_EQ(*c.KeepAlive(lease->id), 0);
  EXPECT_EQ(*c.TimeToLive(lease->id), -1);
  EXPECT_FALSE(*c.RevokeLease(lease->id));
}

TEST_F(EtcdClientTest, ClaimTransactionCreatesOnlyIfAbsent) {
  auto c = Client({etcd_.endpoint()});
  const auto lease = c.GrantLease(5);
  ASSERT_TRUE(lease.ok()) << lease.error;
  // Binary-safe keys and values through the gateway's base64.
  const std::string key = std::string("/t/shards/\x01\xfe", 12);
  const auto first = c.PutIfAbsent(key, "a", lease->id);
  ASSERT_TRUE(first.ok()) << first.error;
  EXPECT_TRUE(first->succeeded);
  const auto second = c.PutIfAbsent(key, "b", 0);
  ASSERT_TRUE(second.ok()) << second.error;
  EXPECT_FALSE(second->succeeded);

  const auto r = c.RangePrefix("/t/");
  ASSERT_TRUE(r.ok()) << r.error;
  ASSERT_EQ(r->kvs.size(), 1u);
  EXPECT_EQ(r->kvs[0].key, key);
  EXPECT_EQ(r->kvs[0].value, "a");
  EXPECT_EQ(r->kvs[0].lease, lease->id);
  // The txn's revision is the key's create_revision (the epoch Ownership hands out).
  EXPECT_EQ(r->kvs[0].create_revision, first->revision);
  EXPECT_EQ(r->kvs[0].mod_revision, first->revision);

  // Deleting needs the right create_revision.
  const auto wrong = c.DeleteIfCreated(key, first->revision + 100);
  ASSERT_TRUE(wrong.ok()) << wrong.error;
  EXPECT_FALSE(wrong->succeeded);
  const auto right = c.DeleteIfCreated(key, first->revision);
  ASSERT_TRUE(right.ok()) << right.error;
  EXPECT_TRUE(right->succeeded);
  EXPECT_TRUE(c.RangePrefix("/t/")->kvs.empty());
  // A new claim of the same key gets a later revision.
  const auto again = c.PutIfAbsent(key, "c", 0);
  ASSERT_TRUE(again.ok()) << again.error;
  EXPECT_GT(again->revision, first->revision);
}

TEST_F(EtcdClientTest, EtcdErrorNamesEndpointAndMessage) {
  auto c = Client({etcd_.endpoint()});
  const auto r = c.PutIfAbsent("/t/x", "v", 12345);  // no such lease
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error.find("/v3/kv/txn"), std::string::npos) << r.error;
  EXPECT_NE(r.error.find(etcd_.endpoint()), std::string::npos) << r.error;
  EXPECT_NE(r.error.find("requested lease not found"), std::string::npos) << r.error;
}

TEST_F(EtcdClientTest, FailsOverToTheNextEndpoint) {
  const std::string dead = DeadEndpoint();
  auto c = Client({dead, etcd_.endpoint()});
  const auto r = c.RangePrefix("/t/");
  ASSERT_TRUE(r.ok()) << r.error;
  EXPECT_EQ(c.current_endpoint(), etcd_.endpoint());
  // The answering endpoint is tried first from now on.
  ASSERT_TRUE(c.RangePrefix("/t/").ok());
  EXPECT_EQ(c.current_endpoint(), etcd_.endpoint());
}

TEST_F(EtcdClientTest, AllEndpointsDownNamesEach) {
  SilentListener silent;
  const std::string dead = DeadEndpoint();
  auto c = Client({dead, silent.url()});
  const auto t0 = std::chrono::steady_clock::now();
  const auto r = c.GrantLease(2);
  const auto elapsed = std::chrono::steady_clock::now() - t0;
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error.find("no endpoint answered"), std::string::npos) << r.error;
  EXPECT_NE(r.error.find(dead + ": "), std::string::npos) << r.error;
  EXPECT_NE(r.error.find(silent.url() + ": Timeout was reached (after 500 ms)"), std::string::npos)
      << r.error;
  // The silent endpoint cost the request timeout, not more: a bound on the wait, with the
  // whole second of slack a loaded machine may need.
  EXPECT_LT(elapsed, milliseconds(1500));
}

}  // namespace
}  // namespace aemc::cluster
