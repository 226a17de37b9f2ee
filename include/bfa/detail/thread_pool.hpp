#pragma once
/// @file detail/thread_pool.hpp
/// A fixed team of threads for batch pruning. Workers are started once (at
/// configuration) and parked on a condition variable; `run` hands every member of the
/// team the same task and waits for all of them, without allocating.

#include <condition_variable>
#include <cstdint>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

#include "bfa/detail/in_use.hpp"
#include "bfa/tensor.hpp"

namespace bfa::detail {

class ThreadPool {
 public:
  using Task = void (*)(void* context, Index member);

  /// A team of `size` members: the calling thread plus size − 1 workers.
  explicit ThreadPool(Index size) {
    for (Index i = 1; i < size; ++i) workers_.emplace_back([this, i] { work(i); });
  }
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;
  ~ThreadPool() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    start_.notify_all();
    for (std::thread& t : workers_) t.join();
  }

  Index size() const noexcept { return Index(workers_.size()) + 1; }

  /// Runs task(context, m) for every member m in [0, size()); member 0 is the caller.
  /// Rethrows the first exception a member threw. One run at a time: a run called while
  /// another is under way (from another thread, or from a task) throws ConcurrentUse.
  void run(Task task, void* context) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (running_) fail_concurrent("ThreadPool::run", "thread pool");
      running_ = true;
      task_ = task;
      context_ = context;
      pending_ = Index(workers_.size());
      error_ = nullptr;
      ++generation_;
    }
    start_.notify_all();
    std::exception_ptr mine;
    try {
      task(context, 0);
    } catch (...) {
      mine = std::current_exception();
    }
    std::unique_lock<std::mutex> lock(mutex_);
    done_.wait(lock, [this] { return pending_ == 0; });
    running_ = false;
    if (mine) std::rethrow_exception(mine);
    if (error_) std::rethrow_exception(error_);
  }

 private:
  void work(Index member) {
    std::uint64_t seen = 0;
    for (;;) {
      Task task;
      void* context;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        start_.wait(lock, [&] { return stop_ || generation_ != seen; });
        if (stop_) return;
        seen = generation_;
        task = task_;
        context = context_;
      }
      std::exception_ptr error;
      try {
        task(context, member);
      } catch (...) {
        error = std::current_exception();
      }
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (error && !error_) error_ = error;
        if (--pending_ == 0) done_.notify_one();
      }
    }
  }

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable start_, done_;
  Task task_ = nullptr;
  void* context_ = nullptr;
  Index pending_ = 0;
  std::uint64_t generation_ = 0;
  bool stop_ = false;
  bool running_ = false;  // a run is under way (its caller waits for the team)
  std::exception_ptr error_;
};

}  // namespace bfa::detail
