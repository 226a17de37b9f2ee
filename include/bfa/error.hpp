#pragma once
/// @file error.hpp
/// The exception types of the library and the two checking macros.
///
/// Two tiers: `BFA_CHECK` is always on and guards the API boundary (shapes,
/// configuration, files); `BFA_ASSERT` is for internal invariants and compiles away
/// under NDEBUG. Messages are built only on failure, through a cold helper, so the
/// check costs one branch on the hot path.

#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>

namespace bfa {

/// Bad shapes or configuration given to a public entry point (docs/semantics.md).
class InvalidArgument : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

/// A non-finite score met while the strict option is set (docs/semantics.md).
class NonFiniteError : public InvalidArgument {
 public:
  using InvalidArgument::InvalidArgument;
};

/// A file (or an in-memory image of one) that breaks its format (docs/file-formats.md).
/// The message names the file and the rule it breaks.
class FormatError : public InvalidArgument {
 public:
  using InvalidArgument::InvalidArgument;
};

/// A file that cannot be opened, mapped or written.
class IoError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A second call on an object that allows one call at a time (a Pruner, a Selector, a
/// HierarchicalSelector, a thread pool) while the first is still running: a bug in the
/// caller, refused before it touches the object's scratch (docs/semantics.md, "Thread
/// safety"). The running call is not disturbed.
class ConcurrentUse : public std::logic_error {
 public:
  using std::logic_error::logic_error;
};

namespace detail {

/// Concatenates the streamable arguments into one string.
template <class... Args>
std::string concat(Args&&... args) {
  std::ostringstream os;
  (os << ... << std::forward<Args>(args));
  return os.str();
}

/// Throws `E(message)`; kept out of line of the caller's hot path.
template <class E>
[[noreturn]] __attribute__((cold, noinline)) void fail(const std::string& message) {
  throw E(message);
}

}  // namespace detail
}  // namespace bfa

#define BFA_LIKELY(x) __builtin_expect(!!(x), 1)
#define BFA_UNLIKELY(x) __builtin_expect(!!(x), 0)

/// Throws `bfa::InvalidArgument` with the concatenated message when `cond` is false.
/// Usage: `BFA_CHECK(d == in, "tokens have D=", d, " but the intra head expects ", in);`
#define BFA_CHECK(cond, ...)                                                           \
  do {                                                                                 \
    if (BFA_UNLIKELY(!(cond)))                                                         \
      ::bfa::detail::fail<::bfa::InvalidArgument>(::bfa::detail::concat(__VA_ARGS__)); \
  } while (0)

/// Like BFA_CHECK, with the exception type given first.
#define BFA_CHECK_AS(Exception, cond, ...)                                                         \
  do {                                                                                             \
    if (BFA_UNLIKELY(!(cond))) ::bfa::detail::fail<Exception>(::bfa::detail::concat(__VA_ARGS__)); \
  } while (0)

#ifdef NDEBUG
#define BFA_ASSERT(cond) ((void)0)
#else
#include <cassert>
#define BFA_ASSERT(cond) assert(cond)
#endif
