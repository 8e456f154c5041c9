// EchoLearner and SeqWindow on hand-made sequences (expected values worked out in comments).
#include <gtest/gtest.h>

#include "aemc/server/echo_learner.h"
#include "aemc/server/seq_window.h"

namespace aemc::server {
namespace {

TEST(ServerEchoLearner, OffsetIsTheMinimumOverInformativeEchoes) {
  EchoLearner l(4);
  EXPECT_FALSE(l.offset_learned());
  EXPECT_FALSE(l.delay_s().has_value());
  // Sent at server 1000, 2000, 3000 on arrival (apply_at 0); applied at plant 51000, 51500,
  // 53200: offsets 50000, 49500, 50200 -> min 49500.
  l.OnSent(1, 1000, 0, 100);
  l.OnSent(2, 2000, 0, 200);
  l.OnSent(3, 3000, 0, 300);
  EXPECT_TRUE(l.OnEcho(1, 51000));
  EXPECT_FALSE(l.OnEcho(1, 51000));  // the same command echoed again: nothing new
  EXPECT_TRUE(l.OnEcho(2, 51500));
  EXPECT_TRUE(l.OnEcho(3, 53200));
  EXPECT_FALSE(l.OnEcho(9, 60000));  // never sent
  ASSERT_TRUE(l.offset_learned());
  EXPECT_EQ(l.offset_down_us(), 49500);
  // Delays 50900, 51300, 52900 -> median 51300.
  EXPECT_EQ(l.delay_us(), 51300);
  EXPECT_DOUBLE_EQ(*l.delay_s(), 0.0513);
}

TEST(ServerEchoLearner, BufferedCommandsDoNotFeedTheOffset) {
  EchoLearner l(4);
  l.OnSent(1, 1000, 0, 0);
  l.OnEcho(1, 51000);  // offset 50000
  // Sent at 2000 to apply at 72000 (offset + margin 20000); applied exactly then: it only
  // says it arrived in time.
  l.OnSent(2, 2000, 72000, 0);
  l.OnEcho(2, 72000);
  EXPECT_EQ(l.offset_down_us(), 50000);
  // Applied after its apply time: it arrived late, an exact sample (offset 80000); the
  // minimum stays until the window forgets the 50000.
  for (std::uint64_t s = 3; s <= 6; ++s) {
    l.OnSent(s, 1000 * static_cast<std::int64_t>(s), 1, 0);
    l.OnEcho(s, 1000 * static_cast<std::int64_t>(s) + 80000);
  }
  EXPECT_EQ(l.offset_down_us(), 80000);  // window 4: only the late ones left
  l.Reset();
  EXPECT_FALSE(l.offset_learned());
  EXPECT_FALSE(l.OnEcho(6, 90000));
}

TEST(ServerSeqWindow, DuplicatesOrderAndAge) {
  SeqWindow w(3);
  EXPECT_EQ(w.Check(5, 500), SeqWindow::Verdict::kNew);
  w.Insert(5, 500);
  w.Insert(7, 700);
  EXPECT_EQ(w.Check(5, 500), SeqWindow::Verdict::kDuplicate);
  EXPECT_EQ(w.Check(6, 600), SeqWindow::Verdict::kNew);             // a late one, in order
  EXPECT_EQ(w.Check(6, 700), SeqWindow::Verdict::kStampBackwards);  // not before seq 7
  EXPECT_EQ(w.Check(6, 500), SeqWindow::Verdict::kStampBackwards);  // not after seq 5
  EXPECT_EQ(w.Check(8, 650), SeqWindow::Verdict::kStampBackwards);
  EXPECT_EQ(w.Check(4, 100), SeqWindow::Verdict::kNew);  // window not full: still checkable
  w.Insert(8, 800);
  EXPECT_EQ(w.Check(4, 100), SeqWindow::Verdict::kTooOld);  // full: below its range
  w.Insert(9, 900);                                         // drops 5
  EXPECT_EQ(w.size(), 3u);
  EXPECT_EQ(w.Check(5, 500), SeqWindow::Verdict::kTooOld);
  w.Clear();
  EXPECT_EQ(w.Check(5, 500), SeqWindow::Verdict::kNew);
}

}  // namespace
}  // namespace aemc::server
