/// @file annotate/text_files.cpp
/// The plain-text annotation files (annotate.hpp, docs/annotation.md): the phase-interval
/// table and its file, and the box file. Both are read line by line with one reader that
/// names the file and line in every message.

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <istream>
#include <iterator>
#include <map>
#include <optional>
#include <ostream>
#include <sstream>
#include <string>
#include <string_view>
#include <system_error>
#include <tuple>
#include <vector>

#include "bfa/annotate.hpp"
#include "bfa/io/file.hpp"
#include "internal.hpp"

namespace bfa {

using annotate_internal::kPhaseNames;

namespace {

/// Splits a line at whitespace, after cutting it at '#'.
std::vector<std::string_view> split_fields(std::string_view line) {
  const std::size_t hash = line.find('#');
  if (hash != std::string_view::npos) line = line.substr(0, hash);
  std::vector<std::string_view> fields;
  constexpr std::string_view kSpace = " \t\r\v\f";
  std::size_t pos = 0;
  while (true) {
    pos = line.find_first_not_of(kSpace, pos);
    if (pos == std::string_view::npos) break;
    const std::size_t end = std::min(line.find_first_of(kSpace, pos), line.size());
    fields.push_back(line.substr(pos, end - pos));
    pos = end;
  }
  return fields;
}

/// Reads the lines of one text file, keeping the line number for error messages.
class LineReader {
 public:
  LineReader(std::istream& in, const std::string& source) : in_(in), source_(source) {}

  /// The next line with at least one field; false at the end.
  bool next(std::vector<std::string_view>& fields) {
    while (std::getline(in_, line_)) {
      ++line_no_;
      fields = split_fields(line_);
      if (!fields.empty()) return true;
    }
    if (in_.bad()) detail::fail<IoError>(detail::concat("reading ", source_, " failed"));
    return false;
  }

  Index line_no() const noexcept { return line_no_; }

  template <class... Args>
  [[noreturn]] void fail(Args&&... args) const {
    detail::fail<FormatError>(
        detail::concat(source_, ":", line_no_, ": ", std::forward<Args>(args)...));
  }

  Index index(std::string_view tok, const char* what) const {
    // from_chars would take a '-'; the formats have no negative integers.
    if (tok.empty() || tok[0] < '0' || tok[0] > '9')
      fail(what, " '", tok, "' is not a non-negative integer");
    Index v = 0;
    const auto [ptr, ec] = std::from_chars(tok.data(), tok.data() + tok.size(), v);
    if (ec == std::errc::result_out_of_range) fail(what, " '", tok, "' is out of range");
    if (ec != std::errc() || ptr != tok.data() + tok.size())
      fail(what, " '", tok, "' is not a non-negative integer");
    return v;
  }

  Index frame(std::string_view tok, const char* what) const {
    const Index f = index(tok, what);
    if (f > kMaxFrame)
      fail(what, " ", f, " exceeds the largest supported frame number ", kMaxFrame);
    return f;
  }

  double number(std::string_view tok, const char* what) const {
    double v = 0;
    const auto [ptr, ec] =
        std::from_chars(tok.data(), tok.data() + tok.size(), v, std::chars_format::general);
    if (ec == std::errc::result_out_of_range) fail(what, " '", tok, "' is out of range");
    if (ec != std::errc() || ptr != tok.data() + tok.size())
      fail(what, " '", tok, "' is not a number");
    if (!std::isfinite(v)) fail(what, " '", tok, "' is not a finite number");
    return v;
  }

 private:
  std::istream& in_;
  const std::string& source_;
  std::string line_;
  Index line_no_ = 0;
};

// The whole file, read without blocking on a FIFO and without a mapping (io/file.hpp);
// the parsers then read it from memory.
std::istringstream open_for_reading(const std::string& path, const char* what) {
  const std::vector<std::uint8_t> bytes = io::read_regular_file(path, what);
  return std::istringstream(std::string(bytes.begin(), bytes.end()));
}

}  // namespace

// ------------------------------------------------------------------------------------
// PhaseTable

void PhaseTable::add(const PhaseInterval& iv) {
  BFA_CHECK(iv.episode >= 0, "phase interval has episode=", iv.episode, " but must be >= 0");
  BFA_CHECK(iv.arm >= 0, "phase interval has arm=", iv.arm, " but must be >= 0");
  BFA_CHECK(iv.first >= 0, "phase interval has first frame ", iv.first, " but must be >= 0");
  BFA_CHECK(iv.first <= iv.last, "phase interval has first frame ", iv.first, " after last frame ",
            iv.last);
  BFA_CHECK(iv.last <= kMaxFrame, "phase interval has last frame ", iv.last,
            " beyond the largest supported frame number ", kMaxFrame);
  BFA_CHECK(static_cast<std::size_t>(iv.phase) < std::size(kPhaseNames),
            "phase interval has an unknown phase value ", static_cast<int>(iv.phase));
  if (const auto other = overlapping(iv))
    detail::fail<InvalidArgument>(detail::concat("phase interval of episode ", iv.episode, " arm ",
                                                 iv.arm, " frames ", iv.first, "..", iv.last,
                                                 " overlaps frames ", other->first, "..",
                                                 other->last, " (", phase_name(other->phase), ")"));
  by_key_[{iv.episode, iv.arm}][iv.first] = Span{iv.last, iv.phase};
  ++size_;
}

std::optional<PhaseInterval> PhaseTable::overlapping(const PhaseInterval& iv) const {
  const auto k = by_key_.find({iv.episode, iv.arm});
  if (k == by_key_.end()) return std::nullopt;
  // Intervals of a key are disjoint, so only the last one starting at or before iv.last
  // can reach iv.first.
  auto it = k->second.upper_bound(iv.last);
  if (it == k->second.begin()) return std::nullopt;
  --it;
  if (it->second.last < iv.first) return std::nullopt;
  return PhaseInterval{iv.episode, iv.arm, it->second.phase, it->first, it->second.last};
}

Phase PhaseTable::phase(Index episode, Index arm, Index frame) const {
  const auto k = by_key_.find({episode, arm});
  if (k == by_key_.end()) return Phase::idle;
  auto it = k->second.upper_bound(frame);
  if (it == k->second.begin()) return Phase::idle;
  --it;
  return it->second.last >= frame ? it->second.phase : Phase::idle;
}

std::vector<Phase> PhaseTable::frames(Index episode, Index arm, Index num_frames) const {
  BFA_CHECK(num_frames >= 0, "num_frames=", num_frames, " but must be >= 0");
  std::vector<Phase> out(static_cast<std::size_t>(num_frames), Phase::idle);
  const auto k = by_key_.find({episode, arm});
  if (k == by_key_.end()) return out;
  for (const auto& [first, span] : k->second) {
    if (first >= num_frames) break;
    const Index end = std::min(span.last + 1, num_frames);
    std::fill(out.begin() + first, out.begin() + end, span.phase);
  }
  return out;
}

std::vector<PhaseInterval> PhaseTable::intervals() const {
  std::vector<PhaseInterval> out;
  out.reserve(size_);
  for (const auto& [k, spans] : by_key_)
    for (const auto& [first, span] : spans)
      out.push_back(PhaseInterval{k.first, k.second, span.phase, first, span.last});
  return out;
}

std::vector<Index> PhaseTable::episodes() const {
  std::vector<Index> out;
  for (const auto& entry : by_key_)
    if (out.empty() || out.back() != entry.first.first) out.push_back(entry.first.first);
  return out;
}

Index PhaseTable::end_frame(Index episode) const {
  Index end = 0;
  for (auto it = by_key_.lower_bound({episode, 0});
       it != by_key_.end() && it->first.first == episode; ++it)
    if (!it->second.empty()) end = std::max(end, std::prev(it->second.end())->second.last + 1);
  return end;
}

PhaseTable read_phase_intervals(std::istream& in, const std::string& source) {
  PhaseTable table;
  LineReader reader(in, source);
  // Where each interval came from, so an overlap can name both lines.
  std::map<std::tuple<Index, Index, Index>, Index> line_of;
  std::vector<std::string_view> f;
  while (reader.next(f)) {
    if (f.size() != 5)
      reader.fail("expected 5 fields (episode arm phase first_frame last_frame) but found ",
                  f.size());
    PhaseInterval iv;
    iv.episode = reader.index(f[0], "episode");
    iv.arm = reader.index(f[1], "arm");
    const std::optional<Phase> phase = phase_from_name(f[2]);
    if (!phase)
      reader.fail("unknown phase '", f[2],
                  "' (expected idle, approaching, starting-operation, moving-with-object or "
                  "retracting; '_' may replace '-')");
    iv.phase = *phase;
    iv.first = reader.frame(f[3], "first_frame");
    iv.last = reader.frame(f[4], "last_frame");
    if (iv.first > iv.last) reader.fail("first_frame ", iv.first, " is after last_frame ", iv.last);
    if (const auto other = table.overlapping(iv))
      reader.fail("episode ", iv.episode, " arm ", iv.arm, " frames ", iv.first, "..", iv.last,
                  " overlap frames ", other->first, "..", other->last, " on line ",
                  line_of[{iv.episode, iv.arm, other->first}]);
    table.add(iv);
    line_of[{iv.episode, iv.arm, iv.first}] = reader.line_no();
  }
  return table;
}

PhaseTable parse_phase_intervals(const std::string& text, const std::string& source) {
  std::istringstream in(text);
  return read_phase_intervals(in, source);
}

PhaseTable load_phase_intervals(const std::string& path) {
  std::istringstream in = open_for_reading(path, "phase file");
  return read_phase_intervals(in, path);
}

void write_phase_intervals(std::ostream& out, const PhaseTable& table) {
  out << "# episode arm phase first_frame last_frame\n";
  for (const PhaseInterval& iv : table.intervals())
    out << iv.episode << ' ' << iv.arm << ' ' << phase_name(iv.phase) << ' ' << iv.first << ' '
        << iv.last << '\n';
}

std::string format_phase_intervals(const PhaseTable& table) {
  std::ostringstream out;
  write_phase_intervals(out, table);
  return out.str();
}

void save_phase_intervals(const std::string& path, const PhaseTable& table) {
  io::write_file_atomically(path, format_phase_intervals(table));
}

// ------------------------------------------------------------------------------------
// Box files

BoxTable read_boxes(std::istream& in, const std::string& source) {
  BoxTable table;
  table.source = source;
  LineReader reader(in, source);
  std::vector<std::string_view> f;
  while (reader.next(f)) {
    if (f.size() != 8)
      reader.fail("expected 8 fields (episode frame view kind x0 y0 x1 y1) but found ", f.size());
    LabeledBox b;
    b.line = reader.line_no();
    b.episode = reader.index(f[0], "episode");
    b.frame = reader.frame(f[1], "frame");
    b.view = reader.index(f[2], "view");
    const std::string_view kind = f[3];
    constexpr std::string_view kGripper = "gripper";
    if (kind == "target") {
      b.kind = BoxKind::target;
    } else if (kind == "object") {
      b.kind = BoxKind::object;
    } else if (kind.substr(0, kGripper.size()) == kGripper) {
      if (kind.size() <= kGripper.size() + 1 || kind[kGripper.size()] != ':')
        reader.fail("kind '", kind, "' needs an arm: gripper:<arm>");
      b.kind = BoxKind::gripper;
      b.arm = reader.index(kind.substr(kGripper.size() + 1), "gripper arm");
    } else {
      reader.fail("unknown kind '", kind, "' (expected target, object or gripper:<arm>)");
    }
    b.box.x0 = reader.number(f[4], "x0");
    b.box.y0 = reader.number(f[5], "y0");
    b.box.x1 = reader.number(f[6], "x1");
    b.box.y1 = reader.number(f[7], "y1");
    if (b.box.x1 < b.box.x0)
      reader.fail("x1=", f[6], " is less than x0=", f[4], " (the fields are x0 y0 x1 y1)");
    if (b.box.y1 < b.box.y0)
      reader.fail("y1=", f[7], " is less than y0=", f[5], " (the fields are x0 y0 x1 y1)");
    table.boxes.push_back(b);
  }
  return table;
}

BoxTable parse_boxes(const std::string& text, const std::string& source) {
  std::istringstream in(text);
  return read_boxes(in, source);
}

BoxTable load_boxes(const std::string& path) {
  std::istringstream in = open_for_reading(path, "box file");
  return read_boxes(in, path);
}

}  // namespace bfa
