// What `select`, `prune` and `eval` print and write besides their JSON: the --format
// option, the text summary of a selection, and kept-indices files (safetensors or CSV,
// docs/file-formats.md "Kept indices").
#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cstdio>
#include <iostream>
#include <sstream>

#include "../io/messages.hpp"
#include "bfa/io/file.hpp"
#include "bfa/io/safetensors.hpp"
#include "commands.hpp"
#include "episode_files.hpp"

namespace bfa::cli {

using io::messages::shown;

void add_format_option(CLI::App& cmd, std::string& format) {
  cmd.add_option("--format", format,
                 "what stdout gets: json (one JSON document, the default) or text (a short "
                 "summary for people)")
      ->check(CLI::IsMember({"json", "text"}))
      ->capture_default_str();
}

// ---------------------------------------------------------------------------------------
// the text summary

namespace {

std::string fixed(double x, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", digits, x);
  return buf;
}

// Shortest text that reads back as the same double.
std::string shortest(double x) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, x);
  return std::string(buf, r.ptr);
}

}  // namespace

std::string index_runs(const std::vector<Index>& indices, std::size_t max_runs) {
  std::vector<std::pair<Index, Index>> runs;
  for (const Index g : indices) {
    if (!runs.empty() && runs.back().second + 1 == g)
      runs.back().second = g;
    else
      runs.push_back({g, g});
  }
  std::string out;
  for (std::size_t i = 0; i < runs.size() && i < max_runs; ++i) {
    if (i) out += ",";
    out += std::to_string(runs[i].first);
    if (runs[i].second != runs[i].first) out += "-" + std::to_string(runs[i].second);
  }
  if (runs.size() > max_runs) out += ",... (+" + std::to_string(runs.size() - max_runs) + " runs)";
  if (runs.empty()) out = "none";
  return out;
}

std::string summary_text(const ViewLayout& layout, const SelectionSummary& s) {
  std::ostringstream o;
  o << "K=" << s.size << " of N=" << layout.num_tokens() << " tokens, V=" << layout.num_views()
    << " views, strategy " << s.strategy;
  if (s.pooled) o << " (pooled rows)";
  if (s.adaptive) o << " (adaptive size)";
  o << "\n";
  o << "view  grid     kept  S_inter\n";
  for (Index v = 0; v < layout.num_views(); ++v) {
    char line[128];
    const std::string grid =
        std::to_string(layout.grid(v).rows) + "x" + std::to_string(layout.grid(v).cols);
    const Index kept =
        std::size_t(v) < s.kept_per_view.size() ? s.kept_per_view[std::size_t(v)] : Index(0);
    const std::string inter =
        std::size_t(v) < s.inter.size() ? fixed(s.inter[std::size_t(v)], 4) : std::string("-");
    std::snprintf(line, sizeof line, "%-5lld %-8s %4lld  %s\n", static_cast<long long>(v),
                  grid.c_str(), static_cast<long long>(kept), inter.c_str());
    o << line;
  }
  if (s.pooled) {
    o << "pooled grids:";
    for (const Grid& g : s.pooled_grids) o << " " << g.rows << "x" << g.cols;
    o << "\n";
  } else {
    o << "kept: " << index_runs(s.kept) << "\n";
  }
  o << "non-finite scores replaced by 0: " << s.replaced_nonfinite << "\n";
  return o.str();
}

// ---------------------------------------------------------------------------------------
// kept-indices files

namespace {

bool ends_with_csv(const std::string& path) {
  if (path.size() < 4) return false;
  std::string ext = path.substr(path.size() - 4);
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return char(std::tolower(c)); });
  return ext == ".csv";
}

constexpr const char* kCsvHeader = "index,view,row,col,score";

}  // namespace

bool is_csv_path(const std::string& path) {
  return ends_with_csv(path);
}

std::string kept_csv(const ViewLayout& layout, const std::vector<Index>& kept,
                     const std::vector<double>& scores) {
  std::string out = std::string(kCsvHeader) + "\n";
  for (const Index g : kept) {
    const Index v = layout.view_of(g);
    const Index local = g - layout.offset(v);
    const Index w = layout.grid(v).cols;
    out += std::to_string(g) + "," + std::to_string(v) + "," + std::to_string(local / w) + "," +
           std::to_string(local % w) + ",";
    if (std::size_t(g) < scores.size()) out += shortest(scores[std::size_t(g)]);
    out += "\n";
  }
  return out;
}

void write_kept_file(const std::string& path, const ViewLayout& layout, const KeptOutput& k,
                     io::SafetensorsWriter* writer) {
  if (is_csv_path(path)) {
    const std::string text = kept_csv(layout, k.kept, k.scores);
    io::write_file_atomically(path, text.data(), text.size());
    return;
  }
  io::SafetensorsWriter own;
  io::SafetensorsWriter& w = writer ? *writer : own;
  static_assert(sizeof(Index) == sizeof(std::int64_t), "kept indices are stored as I64");
  w.add_indices("kept", reinterpret_cast<const std::int64_t*>(k.kept.data()),
                {std::int64_t(k.kept.size())});
  w.add_indices("kept_per_view", reinterpret_cast<const std::int64_t*>(k.kept_per_view.data()),
                {std::int64_t(k.kept_per_view.size())});
  w.set_metadata("grids", format_grids(layout));
  w.set_metadata("written_by", k.written_by);
  w.write(path);
}

KeptFile read_kept_file(const std::string& path) {
  KeptFile out;
  out.name = path;
  const std::string file = shown(path, 300);
  if (is_csv_path(path)) {
    const std::vector<std::uint8_t> bytes =
        io::read_regular_file(path, "kept-indices CSV file", std::size_t(1) << 30);
    std::istringstream in(std::string(bytes.begin(), bytes.end()));
    std::string line;
    Index number = 0;
    bool header = false;
    while (std::getline(in, line)) {
      ++number;
      if (!line.empty() && line.back() == '\r') line.pop_back();
      if (line.empty()) continue;
      if (!header) {
        if (line.rfind(kCsvHeader, 0) != 0)
          throw FormatError(file + ": line " + std::to_string(number) + " is '" + shown(line, 80) +
                            "' but a kept-indices CSV starts with the header '" + kCsvHeader + "'");
        header = true;
        continue;
      }
      std::vector<std::string> cells;
      std::size_t pos = 0;
      for (;;) {
        const std::size_t comma = line.find(',', pos);
        cells.push_back(line.substr(pos, comma == std::string::npos ? comma : comma - pos));
        if (comma == std::string::npos) break;
        pos = comma + 1;
      }
      std::array<Index, 4> v{};
      bool ok = cells.size() >= 4;
      for (std::size_t i = 0; ok && i < 4; ++i) {
        const char* first = cells[i].data();
        const char* last = first + cells[i].size();
        const auto r = std::from_chars(first, last, v[i]);
        ok = r.ec == std::errc() && r.ptr == last && !cells[i].empty();
      }
      if (!ok)
        throw FormatError(file + ": line " + std::to_string(number) + " '" + shown(line, 80) +
                          "' is not index,view,row,col,score with integers in the first four "
                          "columns");
      out.kept.push_back(v[0]);
      out.csv_positions.push_back({v[1], v[2], v[3]});
    }
    if (!header)
      throw FormatError(file + ": empty file; a kept-indices CSV starts with '" +
                        std::string(kCsvHeader) + "'");
    return out;
  }
  const io::SafetensorsFile f = io::SafetensorsFile::load(path);
  for (const std::int64_t g : f.indices("kept")) out.kept.push_back(Index(g));
  const auto grids = f.metadata().find("grids");
  if (grids != f.metadata().end()) out.grids = grids->second;
  return out;
}

void check_kept(const KeptFile& k, const ViewLayout& layout, const std::string& layout_source) {
  const std::string file = shown(k.name, 300);
  if (!k.grids.empty() && k.grids != format_grids(layout))
    throw InvalidArgument(file + " was written for grids " + shown(k.grids, 200) + " but " +
                          shown(layout_source, 300) + " has grids " + format_grids(layout));
  std::vector<bool> seen(std::size_t(layout.num_tokens()), false);
  for (std::size_t i = 0; i < k.kept.size(); ++i) {
    const Index g = k.kept[i];
    if (g < 0 || g >= layout.num_tokens())
      throw FormatError(file + ": kept index " + std::to_string(g) + " (entry " +
                        std::to_string(i) + ") is outside [0, N) with N=" +
                        std::to_string(layout.num_tokens()) + " of " + shown(layout_source, 300));
    if (seen[std::size_t(g)])
      throw FormatError(file + ": kept index " + std::to_string(g) + " appears twice");
    seen[std::size_t(g)] = true;
    if (i < k.csv_positions.size()) {
      const Index v = layout.view_of(g);
      const Index local = g - layout.offset(v);
      const Index w = layout.grid(v).cols;
      const auto& p = k.csv_positions[i];
      if (p[0] != v || p[1] != local / w || p[2] != local % w)
        throw FormatError(
            file + ": index " + std::to_string(g) + " is view " + std::to_string(v) + " row " +
            std::to_string(local / w) + " col " + std::to_string(local % w) + " in the grids of " +
            shown(layout_source, 300) + " (" + format_grids(layout) + ") but the file says view " +
            std::to_string(p[0]) + " row " + std::to_string(p[1]) + " col " + std::to_string(p[2]));
    }
  }
}

}  // namespace bfa::cli
