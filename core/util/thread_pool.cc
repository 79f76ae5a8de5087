#include "core/util/thread_pool.h"

#include <algorithm>
#include <atomic>
#include <exception>

namespace piazza {

ThreadPool::ThreadPool(int num_threads) {
  if (num_threads <= 0) {
    num_threads = std::max(1u, std::thread::hardware_concurrency());
  }
  workers_.reserve(num_threads);
  for (int i = 0; i < num_threads; ++i) {
    workers_.emplace_back([this] { WorkerLoop(); });
  }
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  condition_.notify_all();
  for (std::thread& worker : workers_) worker.join();
}

void ThreadPool::WorkerLoop() {
  for (;;) {
    std::function<void()> task;
    {
      std::unique_lock lock(mutex_);
      condition_.wait(lock, [this] { return stopping_ || !tasks_.empty(); });
      if (tasks_.empty()) return;  // stopping_ and nothing left to do.
      task = std::move(tasks_.front());
      tasks_.pop();
    }
    task();
  }
}

void ThreadPool::ParallelFor(size_t begin, size_t end, const std::function<void(size_t)>& fn) {
  if (end <= begin) return;
  // Work is pulled from a shared counter in small chunks so uneven items balance out. The
  // calling thread takes part and waits only for helpers that actually started, so nested
  // use from inside a task cannot deadlock; helpers that start late find nothing to do.
  struct State {
    std::function<void(size_t)> fn;
    std::atomic<size_t> next;
    size_t end = 0;
    size_t chunk = 1;
    std::mutex mutex;
    std::condition_variable idle;
    int active = 0;
    std::exception_ptr error;
  };
  auto state = std::make_shared<State>();
  state->fn = fn;
  state->next = begin;
  state->end = end;
  state->chunk = std::max<size_t>(1, (end - begin) / (8 * (workers_.size() + 1)));

  auto drain = [](State& s) {
    for (;;) {
      const size_t start = s.next.fetch_add(s.chunk);
      if (start >= s.end) return;
      const size_t stop = std::min(s.end, start + s.chunk);
      try {
        for (size_t i = start; i < stop; ++i) s.fn(i);
      } catch (...) {
        std::lock_guard lock(s.mutex);
        if (!s.error) s.error = std::current_exception();
        s.next.store(s.end);
        return;
      }
    }
  };

  const size_t chunks = (end - begin + state->chunk - 1) / state->chunk;
  const size_t helpers = std::min(workers_.size(), chunks > 0 ? chunks - 1 : 0);
  for (size_t i = 0; i < helpers; ++i) {
    Submit([state, drain] {
      {
        std::lock_guard lock(state->mutex);
        if (state->next.load() >= state->end) return;
        ++state->active;
      }
      drain(*state);
      std::lock_guard lock(state->mutex);
      if (--state->active == 0) state->idle.notify_all();
    });
  }
  drain(*state);
  std::unique_lock lock(state->mutex);
  state->idle.wait(lock, [&] { return state->active == 0; });
  if (state->error) std::rethrow_exception(state->error);
}

ThreadPool& ThreadPool::Shared() {
  static ThreadPool pool;
  return pool;
}

}  // namespace piazza
