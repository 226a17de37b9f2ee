#pragma once
// Message helpers shared by the file readers in src/io/ (not installed): every error is
// one bounded line that names the file, whatever bytes the file holds.

#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "bfa/error.hpp"

namespace bfa::io::messages {

/// `s` made fit for a one-line message: control characters escaped as \xNN and, past
/// `max` bytes, cut at a character boundary (names come from the file and may be huge).
inline std::string shown(std::string_view s, std::size_t max = 160) {
  std::string out;
  std::size_t i = 0;
  for (; i < s.size() && out.size() < max; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c < 0x20 || c == 0x7f) {
      static constexpr char kDigits[] = "0123456789abcdef";
      out += "\\x";
      out += kDigits[c >> 4];
      out += kDigits[c & 15];
    } else {
      out += static_cast<char>(c);
    }
  }
  if (i < s.size()) {
    // Drop a multi-byte character the cut may have split (and, simply, the one before).
    while (!out.empty() && (static_cast<unsigned char>(out.back()) & 0xC0) == 0x80) out.pop_back();
    if (!out.empty() && static_cast<unsigned char>(out.back()) >= 0xC0) out.pop_back();
    out += "... (" + std::to_string(s.size()) + " bytes)";
  }
  return out;
}

template <class Int>
std::string shape_text(const std::vector<Int>& shape) {
  constexpr std::size_t kMaxShown = 8;
  std::string out = "[";
  for (std::size_t i = 0; i < shape.size() && i < kMaxShown; ++i) {
    if (i) out += ", ";
    out += std::to_string(shape[i]);
  }
  if (shape.size() > kMaxShown) out += ", ... (" + std::to_string(shape.size()) + " extents)";
  return out + "]";
}

/// Throws FormatError "<file>: <what>", the message the concatenation of `what`.
template <class... What>
[[noreturn]] void fail_in(const std::string& file, What&&... what) {
  bfa::detail::fail<FormatError>(bfa::detail::concat(file, ": ", std::forward<What>(what)...));
}

}  // namespace bfa::io::messages
