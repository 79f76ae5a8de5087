#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <memory>
#include <numeric>
#include <stdexcept>
#include <thread>

#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/memory.h"
#include "core/util/progress.h"
#include "core/util/thread_pool.h"
#include "core/util/timer.h"

namespace piazza {
namespace {

TEST(CheckTest, ThrowsWithFileLineAndMessage) {
  try {
    const int a = 3;
    PZ_CHECK_LT(a, 2) << "extra context";
    FAIL() << "no throw";
  } catch (const CheckError& error) {
    const std::string what = error.what();
    EXPECT_NE(what.find("util_test.cc:"), std::string::npos) << what;
    EXPECT_NE(what.find("(3 < 2)"), std::string::npos) << what;
    EXPECT_NE(what.find("extra context"), std::string::npos) << what;
  }
  EXPECT_NO_THROW(PZ_CHECK(true) << "never evaluated");
}

TEST(ThreadPoolTest, SubmitReturnsResultsAndExceptions) {
  ThreadPool pool(2);
  EXPECT_EQ(pool.NumThreads(), 2);
  auto answer = pool.Submit([] { return 42; });
  auto failure = pool.Submit([]() -> int { throw std::runtime_error("boom"); });
  EXPECT_EQ(answer.get(), 42);
  EXPECT_THROW(failure.get(), std::runtime_error);
}

TEST(ThreadPoolTest, ParallelForVisitsEveryIndexOnce) {
  ThreadPool pool(3);
  std::vector<std::atomic<int>> visits(10007);
  pool.ParallelFor(0, visits.size(), [&](size_t i) { visits[i]++; });
  for (const auto& count : visits) ASSERT_EQ(count.load(), 1);
}

TEST(ThreadPoolTest, NestedParallelForDoesNotDeadlock) {
  ThreadPool pool(2);
  std::atomic<int> sum{0};
  pool.ParallelFor(0, 8, [&](size_t) { pool.ParallelFor(0, 100, [&](size_t) { sum++; }); });
  EXPECT_EQ(sum.load(), 800);
}

TEST(ThreadPoolTest, ParallelForRethrows) {
  ThreadPool pool(2);
  EXPECT_THROW(pool.ParallelFor(0, 1000,
                                [](size_t i) {
                                  if (i == 500) throw std::runtime_error("bad item");
                                }),
               std::runtime_error);
}

TEST(ProgressTest, ReportsStagesAndCancels) {
  std::vector<ProgressEvent> events;
  CancelToken token;
  const Progress progress([&](const ProgressEvent& e) { events.push_back(e); }, token);
  progress.BeginStage("work", 4);
  progress.Advance(2);
  progress.Advance();
  progress.EndStage();
  ASSERT_EQ(events.size(), 4u);
  EXPECT_EQ(events[2].done, 3u);
  EXPECT_TRUE(events[3].finished);
  EXPECT_EQ(events[3].done, 4u);
  EXPECT_NO_THROW(progress.ThrowIfCancelled());
  const CancelToken copy = token;
  copy.Cancel();
  EXPECT_TRUE(progress.IsCancelled());
  EXPECT_THROW(progress.ThrowIfCancelled(), Cancelled);
}

TEST(TimerTest, MeasuresAtLeastTheTimeSleptAndRestarts) {
  // sleep_for waits at least its duration on the steady clock: lower bounds only, so a loaded
  // machine cannot fail this.
  Timer timer;
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  const double first = timer.ElapsedSeconds();
  EXPECT_GE(first, 0.030);
  EXPECT_NEAR(timer.ElapsedMilliseconds(), 1e3 * timer.ElapsedSeconds(), 1.0);
  timer.Restart();
  const double after_restart = timer.ElapsedSeconds();
  std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_GE(timer.ElapsedSeconds(), after_restart + 0.010);
}

TEST(FileTest, AtomicWriteReplacesContentAndReadsBack) {
  const auto dir =
      std::filesystem::temp_directory_path() / ("piazza_util_test_" + std::to_string(::getpid()));
  EnsureDirectory(dir / "a" / "b");
  const auto path = dir / "a" / "b" / "file.txt";
  WriteFileAtomic(path, "first");
  WriteFileAtomic(path, "second");
  EXPECT_EQ(ReadFileToString(path), "second");
  // No temporary files are left behind.
  size_t entries = 0;
  for ([[maybe_unused]] const auto& entry : std::filesystem::directory_iterator(dir / "a" / "b")) {
    ++entries;
  }
  EXPECT_EQ(entries, 1u);
  EXPECT_THROW(ReadFileToString(dir / "missing"), IoError);
  EXPECT_THROW(WriteFileAtomic(dir / "no" / "such" / "dir" / "f", "x"), IoError);
  EXPECT_THROW(EnsureDirectory(path), IoError);  // A file, not a folder.
  std::filesystem::remove_all(dir);
}

// The hub logs what it holds at each checkpoint: the heap in use and the resident set follow
// a 64 MiB block that is allocated, touched and freed.
TEST(MemoryTest, TheHeapInUseAndTheResidentSetFollowAnAllocation) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "AddressSanitizer's allocator reports no mallinfo2 and keeps freed blocks";
#endif
  constexpr size_t kBlock = 64u << 20;
  const MemoryUse before = CurrentMemoryUse();
  ASSERT_GT(before.resident, 0u);
  auto block = std::make_unique<char[]>(kBlock);
  std::memset(block.get(), 1, kBlock);  // Resident once written.
  const MemoryUse held = CurrentMemoryUse();
  EXPECT_GE(held.heap_in_use, before.heap_in_use + kBlock);
  EXPECT_GE(held.resident, before.resident + kBlock * 9 / 10);
  block.reset();
  ReleaseFreeMemory();
  const MemoryUse after = CurrentMemoryUse();
  EXPECT_LE(after.heap_in_use + kBlock, held.heap_in_use);
  EXPECT_LE(after.resident + kBlock * 9 / 10, held.resident);
}

}  // namespace
}  // namespace piazza
