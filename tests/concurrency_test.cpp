// The thread-safety contract (docs/semantics.md, "Thread safety"): one call at a time per
// Pruner, Selector and HierarchicalSelector; a second, concurrent caller is refused with
// bfa::ConcurrentUse (a std::logic_error) and the running call is unharmed. Never a wrong
// result, never a hang.
//
// Its own executable, header-only (the instantiations it needs are at the end), so that
// the tsan preset builds this one file and not the library.

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <future>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "bfa/pruner.hpp"

namespace bfa {
namespace {

using Clock = std::chrono::steady_clock;

/// Runs `body` on its own thread; if it has not returned after `seconds`, the process
/// ends with a message (a deadlock cannot be joined, and the suite must not hang).
void run_with_deadline(const char* what, double seconds, const std::function<void()>& body) {
  std::packaged_task<void()> task(body);
  std::future<void> done = task.get_future();
  std::thread t(std::move(task));
  if (done.wait_for(std::chrono::duration<double>(seconds)) != std::future_status::ready) {
    std::fprintf(stderr, "%s: still running after %.0f s (a deadlock or a hang)\n", what, seconds);
    std::fflush(stderr);
    std::_Exit(1);
  }
  t.join();
  done.get();  // rethrows a failure of the body
}

/// Two threads start together and each calls `call(thread)` until `iterations` calls
/// are done, `seconds` have passed, or there is evidence enough (200 correct calls and 20
/// refused ones). A call returns true for a correct result, false for a wrong one, and
/// throws std::logic_error when it is refused.
struct Race {
  long ok = 0, wrong = 0, refused = 0, other = 0;
  std::string first_refusal;
};

Race race(long iterations, double seconds, const std::function<bool(int)>& call) {
  std::atomic<int> ready{0};
  std::atomic<long> ok{0}, wrong{0}, refused{0}, other{0};
  std::mutex m;
  std::string first_refusal;
  const auto stop = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                       std::chrono::duration<double>(seconds));
  auto worker = [&](int id) {
    ready.fetch_add(1);
    while (ready.load() < 2) {
    }
    for (long i = 0; i < iterations && Clock::now() < stop; ++i) {
      if (ok.load() >= 200 && refused.load() >= 20) break;
      try {
        (call(id) ? ok : wrong).fetch_add(1);
      } catch (const std::logic_error& e) {
        if (refused.fetch_add(1) == 0) {
          std::lock_guard<std::mutex> lock(m);
          first_refusal = e.what();
        }
      } catch (...) {
        other.fetch_add(1);
      }
    }
  };
  std::thread a(worker, 0), b(worker, 1);
  a.join();
  b.join();
  return Race{ok.load(), wrong.load(), refused.load(), other.load(), first_refusal};
}

RowMatrixXf random_tokens(std::uint64_t seed, Index rows, Index cols) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  RowMatrixXf t(rows, cols);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = u(rng);
  return t;
}

// Each thread prunes its own observation into its own buffer; a correct call writes the
// rows a lone call writes.
TEST(Concurrency, TwoThreadsOnOnePrunerAreRefusedNeverWrong) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  const Index D = 64;
  Pruner<float> pruner(Heads<float>::random(D, 3, D, {32}, {16}, Activation::gelu, 3), layout);
  const Index N = layout.num_tokens(), K = pruner.output_size();
  const RowMatrixXf in[2] = {random_tokens(1, N, D), random_tokens(2, N, D)};
  RowMatrixXf want[2] = {RowMatrixXf(K, D), RowMatrixXf(K, D)};
  for (int i = 0; i < 2; ++i) pruner.prune(token_map(in[i]), mutable_token_map(want[i]));
  ASSERT_NE(want[0], want[1]);
  RowMatrixXf out[2] = {RowMatrixXf(K, D), RowMatrixXf(K, D)};
  Race r;
  run_with_deadline("two threads on one Pruner", 60, [&] {
    r = race(4000, 4.0, [&](int id) {
      out[id].setZero();
      pruner.prune(token_map(in[id]), mutable_token_map(out[id]));
      return out[id] == want[id];
    });
  });
  EXPECT_EQ(r.wrong, 0) << r.ok << " correct, " << r.refused << " refused";
  EXPECT_EQ(r.other, 0);
  EXPECT_GE(r.refused, 1) << "two threads in a loop never overlapped, or nothing refused them";
  EXPECT_NE(r.first_refusal.find("Pruner"), std::string::npos) << r.first_refusal;
  // Still usable, with the right result, once the threads are gone.
  pruner.prune(token_map(in[0]), mutable_token_map(out[0]));
  EXPECT_EQ(out[0], want[0]);
}

TEST(Concurrency, TwoThreadsOnOneSelectorAreRefusedNeverWrong) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  const Index N = layout.num_tokens();
  Selector<float> selector(layout, SelectionOptions{});
  std::vector<float> intra[2], inter[2];
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int i = 0; i < 2; ++i) {
    for (Index g = 0; g < N; ++g) intra[i].push_back(u(rng));
    for (int v = 0; v < 3; ++v) inter[i].push_back(u(rng));
  }
  std::vector<Index> want[2];
  for (int i = 0; i < 2; ++i) want[i] = selector.select(intra[i].data(), inter[i].data()).kept;
  ASSERT_NE(want[0], want[1]);
  Selection out[2] = {selector.make_result(), selector.make_result()};
  Race r;
  run_with_deadline("two threads on one Selector", 60, [&] {
    r = race(8000, 4.0, [&](int id) {
      selector.select(intra[id].data(), inter[id].data(), out[id]);
      return out[id].kept == want[id];
    });
  });
  EXPECT_EQ(r.wrong, 0) << r.ok << " correct, " << r.refused << " refused";
  EXPECT_EQ(r.other, 0);
  EXPECT_GE(r.refused, 1);
  EXPECT_NE(r.first_refusal.find("Selector"), std::string::npos) << r.first_refusal;
}

// prune_batch with a team of two, from two threads: each caller hands the same team a
// task (before: both waited in ThreadPool::run for ever).
TEST(Concurrency, TwoThreadsOnOneBatchPrunerNeitherHangNorCorrupt) {
  const ViewLayout layout = ViewLayout::uniform(3, 8, 8);
  const Index D = 16, B = 4;
  PrunerOptions o;
  o.max_batch = B;
  o.threads = 2;
  Pruner<float> pruner(Heads<float>::random(D, 3, D, {16}, {8}, Activation::gelu, 5), layout, o);
  const Index N = layout.num_tokens(), K = pruner.output_size();
  const RowMatrixXf in[2] = {random_tokens(3, B * N, D), random_tokens(4, B * N, D)};
  RowMatrixXf want[2] = {RowMatrixXf(B * K, D), RowMatrixXf(B * K, D)};
  for (int i = 0; i < 2; ++i) pruner.prune_batch(B, token_map(in[i]), mutable_token_map(want[i]));
  RowMatrixXf out[2] = {RowMatrixXf(B * K, D), RowMatrixXf(B * K, D)};
  Race r;
  run_with_deadline("prune_batch from two threads", 60, [&] {
    r = race(4000, 4.0, [&](int id) {
      out[id].setZero();
      pruner.prune_batch(B, token_map(in[id]), mutable_token_map(out[id]));
      return out[id] == want[id];
    });
  });
  EXPECT_EQ(r.wrong, 0) << r.ok << " correct, " << r.refused << " refused";
  EXPECT_EQ(r.other, 0);
  EXPECT_GE(r.refused, 1);
}

// select and prune_batch share the guard: a select while a batch runs is refused too.
TEST(Concurrency, SelectDuringPruneIsRefusedNeverWrong) {
  const ViewLayout layout = ViewLayout::uniform(2, 12, 12);
  const Index D = 32;
  Pruner<float> pruner(Heads<float>::random(D, 2, D, {16}, {8}, Activation::gelu, 6), layout);
  const Index N = layout.num_tokens(), K = pruner.output_size();
  const RowMatrixXf in[2] = {random_tokens(5, N, D), random_tokens(6, N, D)};
  RowMatrixXf want(K, D);
  pruner.prune(token_map(in[0]), mutable_token_map(want));
  const std::vector<Index> want_kept = pruner.select(token_map(in[1])).kept;
  RowMatrixXf out(K, D);
  Race r;
  run_with_deadline("select next to prune", 60, [&] {
    r = race(4000, 4.0, [&](int id) {
      if (id == 0) {
        pruner.prune(token_map(in[0]), mutable_token_map(out));
        return out == want;
      }
      // The returned reference is the Pruner's: read it only while no other call can run,
      // which is never here, so only whether the call was refused is looked at.
      pruner.select(token_map(in[1]));
      return true;
    });
  });
  EXPECT_EQ(r.wrong, 0) << r.ok << " correct, " << r.refused << " refused";
  EXPECT_EQ(r.other, 0);
  EXPECT_GE(r.refused, 1);
  EXPECT_EQ(pruner.select(token_map(in[1])).kept, want_kept);
}

// Deterministic: a call that re-enters the same HierarchicalSelector from its refine
// callback is refused (the same flag a second thread meets).
TEST(Concurrency, ReenteringAHierarchicalSelectorIsRefused) {
  const ViewLayout layout = ViewLayout::uniform(2, 4, 4);
  HierarchicalSelector h(layout, {0.25}, 0.5);
  const Index N = layout.num_tokens();
  std::vector<double> refined(static_cast<std::size_t>(N)), inter = {0.7, 0.4}, err(2, 0.05);
  for (Index g = 0; g < N; ++g) refined[std::size_t(g)] = double((g * 7) % 11) / 11.0;
  std::vector<Index> kept(std::size_t(h.output_size())), per_view(2);
  std::vector<Index> kept2 = kept, per_view2 = per_view;
  bool refused = false;
  std::string message;
  h.select_refining(
      refined.data(), inter.data(), err.data(),
      [&](const Index*, Index) {
        if (refused) return;
        try {
          h.select(refined.data(), inter.data(), kept2.data(), per_view2.data());
        } catch (const std::logic_error& e) {
          refused = true;
          message = e.what();
        }
      },
      kept.data(), per_view.data());
  EXPECT_TRUE(refused);
  EXPECT_NE(message.find("HierarchicalSelector"), std::string::npos) << message;
  // Free again afterwards.
  EXPECT_NO_THROW(h.select(refined.data(), inter.data(), kept2.data(), per_view2.data()));
}

// Deterministic: a thread pool whose task calls run on the same pool is refused (before:
// the inner run waited for the outer one, for ever).
TEST(Concurrency, ReenteringAThreadPoolIsRefused) {
  run_with_deadline("re-entered thread pool", 30, [] {
    detail::ThreadPool pool(2);
    struct Ctx {
      detail::ThreadPool* pool;
      std::atomic<int> refused{0};
    } ctx{&pool};
    auto inner = [](void*, Index) {};
    auto outer = [](void* p, Index member) {
      auto& c = *static_cast<Ctx*>(p);
      if (member != 0) return;
      try {
        c.pool->run(
            +[](void*, Index) {}, nullptr);
      } catch (const std::logic_error&) {
        c.refused.fetch_add(1);
      }
    };
    (void)inner;
    pool.run(+outer, &ctx);
    EXPECT_EQ(ctx.refused.load(), 1);
    pool.run(
        +[](void*, Index) {}, nullptr);  // usable afterwards
  });
}

// A copy (Selector, HierarchicalSelector) is a new object: one per thread runs freely.
TEST(Concurrency, CopiesRunSideBySide) {
  const ViewLayout layout = ViewLayout::uniform(3, 10, 10);
  const Index N = layout.num_tokens();
  const Selector<float> proto(layout, SelectionOptions{});
  std::vector<float> intra(static_cast<std::size_t>(N)), inter = {0.5f, 0.9f, 0.2f};
  for (Index g = 0; g < N; ++g) intra[std::size_t(g)] = float((g * 13) % 17) / 17.0f;
  Selector<float> mine = proto;
  const std::vector<Index> want = mine.select(intra.data(), inter.data()).kept;
  Selector<float> copies[2] = {proto, proto};
  Race r = race(3000, 4.0, [&](int id) {
    Selection out = copies[id].make_result();
    copies[id].select(intra.data(), inter.data(), out);
    return out.kept == want;
  });
  EXPECT_EQ(r.wrong, 0);
  EXPECT_EQ(r.refused, 0) << r.first_refusal;
  EXPECT_EQ(r.other, 0);
}

}  // namespace

// This executable does not link the library: its own instantiations.
template class Mlp<float>;
template struct Heads<float>;
template class Selector<float>;
template class Pruner<float>;

}  // namespace bfa
