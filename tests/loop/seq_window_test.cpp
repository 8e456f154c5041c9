// SeqWindow on a hand-made sequence (expected verdicts worked out in comments). The echo
// learning is control::DelayEstimator, tested in tests/control/reference_timing_test.cpp and,
// through the session, in session_test.cpp.
#include <gtest/gtest.h>

#include "aemc/loop/seq_window.h"

namespace aemc::loop {
namespace {

TEST(LoopSeqWindow, DuplicatesOrderAndAge) {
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
}  // namespace aemc::loop
