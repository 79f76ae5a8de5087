#pragma once
// A fixed-size pool of worker threads with a FIFO task queue. Submit() may be called from
// any thread, including from a task. The destructor finishes queued tasks and joins.

#include <condition_variable>
#include <functional>
#include <future>
#include <mutex>
#include <queue>
#include <thread>
#include <type_traits>
#include <vector>

namespace piazza {

class ThreadPool {
 public:
  // `num_threads` <= 0 means one thread per hardware core.
  explicit ThreadPool(int num_threads = 0);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int NumThreads() const { return static_cast<int>(workers_.size()); }

  // Queues `fn`; the future carries its result or its exception.
  template <typename Fn>
  auto Submit(Fn&& fn) -> std::future<std::invoke_result_t<Fn>> {
    using Result = std::invoke_result_t<Fn>;
    auto task = std::make_shared<std::packaged_task<Result()>>(std::forward<Fn>(fn));
    std::future<Result> future = task->get_future();
    {
      std::lock_guard lock(mutex_);
      tasks_.emplace([task] { (*task)(); });
    }
    condition_.notify_one();
    return future;
  }

  // Runs fn(i) for i in [begin, end) split into contiguous chunks over the workers and the
  // calling thread; returns when all are done and rethrows the first exception.
  void ParallelFor(size_t begin, size_t end, const std::function<void(size_t)>& fn);

  // The process-wide pool, sized to the machine, created on first use.
  static ThreadPool& Shared();

 private:
  void WorkerLoop();

  std::vector<std::thread> workers_;
  std::queue<std::function<void()>> tasks_;
  std::mutex mutex_;
  std::condition_variable condition_;
  bool stopping_ = false;
};

}  // namespace piazza
