// Labels and features files of `bfa annotate`, `bfa train` and `bfa viz timeline`.
#include "episode_files.hpp"

#include <charconv>
#include <optional>
#include <string_view>

#include "bfa/error.hpp"
#include "commands.hpp"

namespace bfa::cli {
namespace {

[[noreturn]] void fail(const std::string& file, const std::string& what) {
  detail::fail<FormatError>(file + ": " + what);
}

std::string shape_str(const std::vector<std::int64_t>& s) {
  std::string out = "[";
  for (std::size_t i = 0; i < s.size(); ++i) out += (i ? ", " : "") + std::to_string(s[i]);
  return out + "]";
}

// A positive decimal integer with no sign, no spaces and no leading zeros beyond "0".
bool parse_count(std::string_view text, Index& out) {
  if (text.empty() || (text.size() > 1 && text[0] == '0')) return false;
  long long v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || end != text.data() + text.size() || v < 0) return false;
  out = Index(v);
  return true;
}

// The episode number of `prefix.{e}`, std::nullopt when `name` is not under `prefix.`;
// a malformed suffix is an error (it is a typo, not another tensor).
std::optional<Index> episode_of(const std::string& file, const std::string& name,
                                std::string_view prefix) {
  if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0 ||
      name[prefix.size()] != '.')
    return std::nullopt;
  Index e = 0;
  if (!parse_count(std::string_view(name).substr(prefix.size() + 1), e))
    fail(file, "tensor '" + name + "' is not of the form " + std::string(prefix) +
                   ".{e} with e an episode number (0, 1, 2, ...)");
  return e;
}

ViewLayout layout_from_metadata(const io::SafetensorsFile& f) {
  const auto it = f.metadata().find("grids");
  if (it == f.metadata().end())
    fail(f.name(),
         "has no metadata key 'grids' (the views' patch grids HxW, e.g. \"16x16,16x16,16x16\")");
  std::vector<Grid> grids;
  std::string error;
  if (!parse_grids(it->second, grids, error))
    fail(f.name(), "metadata 'grids' = '" + it->second + "': " + error);
  return ViewLayout(grids);
}

}  // namespace

bool parse_pair(const std::string& text, Index& a, Index& b, bool allow_single) {
  const std::size_t x = text.find('x');
  Index p = 0, q = 0;
  if (x == std::string::npos) {
    if (!allow_single || !parse_count(text, p) || p < 1) return false;
    a = b = p;
    return true;
  }
  if (!parse_count(std::string_view(text).substr(0, x), p) ||
      !parse_count(std::string_view(text).substr(x + 1), q) || p < 1 || q < 1)
    return false;
  a = p;
  b = q;
  return true;
}

std::vector<std::string> split_commas(const std::string& text) {
  std::vector<std::string> out;
  std::size_t pos = 0;
  for (;;) {
    const std::size_t comma = text.find(',', pos);
    out.push_back(text.substr(pos, comma == std::string::npos ? comma : comma - pos));
    if (comma == std::string::npos) return out;
    pos = comma + 1;
  }
}

bool parse_grids(const std::string& text, std::vector<Grid>& grids, std::string& error) {
  std::vector<Grid> out;
  for (const std::string& item : split_commas(text)) {
    Grid g;
    if (!parse_pair(item, g.rows, g.cols)) {
      error = "'" + item + "' is not a grid HxW of two integers >= 1 (e.g. 16x16)";
      return false;
    }
    out.push_back(g);
  }
  grids = std::move(out);
  return true;
}

std::vector<Index> parse_index_list(const std::string& text, const char* option, Index min_value,
                                    std::optional<Index> dash) {
  std::vector<Index> out;
  if (text.empty()) return out;
  for (const std::string& item : split_commas(text)) {
    if (dash && item == "-") {
      out.push_back(*dash);
      continue;
    }
    std::size_t used = 0;
    long long v = 0;
    try {
      v = std::stoll(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (item.empty() || used != item.size() || v < min_value)
      throw UsageError(std::string(option) + " '" + text + "': '" + item +
                       "' is not an integer >= " + std::to_string(min_value) +
                       (dash ? " or '-'" : ""));
    out.push_back(Index(v));
  }
  return out;
}

std::string format_grids(const ViewLayout& layout) {
  std::string out;
  for (Index v = 0; v < layout.num_views(); ++v)
    out += (v ? "," : "") + std::to_string(layout.grid(v).rows) + "x" +
           std::to_string(layout.grid(v).cols);
  return out;
}

void save_labels(const std::string& path, const ViewLayout& layout,
                 const std::vector<EpisodeLabels>& episodes,
                 const std::map<std::string, std::string>& extra) {
  io::SafetensorsWriter w;
  for (const auto& [k, v] : extra) w.set_metadata(k, v);
  w.set_metadata("grids", format_grids(layout));
  for (const EpisodeLabels& e : episodes) {
    BFA_CHECK(e.patch.cols() == layout.num_tokens() && e.view.cols() == layout.num_views() &&
                  e.view.rows() == e.patch.rows(),
              "episode ", e.episode, " has labels ", e.patch.rows(), " x ", e.patch.cols(), " and ",
              e.view.rows(), " x ", e.view.cols(), " but the layout has N=", layout.num_tokens(),
              " and V=", layout.num_views());
    const std::string id = std::to_string(e.episode);
    w.add_matrix("patch." + id, e.patch.data(), {e.patch.rows(), e.patch.cols()});
    w.add_matrix("view." + id, e.view.data(), {e.view.rows(), e.view.cols()});
  }
  w.write(path);
}

LabelsFile load_labels(const std::string& path) {
  const io::SafetensorsFile f = io::SafetensorsFile::load(path);
  LabelsFile out;
  out.name = f.name();
  out.layout = layout_from_metadata(f);
  const Index n = out.layout.num_tokens(), v = out.layout.num_views();
  std::map<Index, const io::TensorInfo*> patch, view;
  for (const io::TensorInfo& t : f.tensors()) {
    if (const auto e = episode_of(f.name(), t.name, "patch")) patch[*e] = &t;
    if (const auto e = episode_of(f.name(), t.name, "view")) view[*e] = &t;
  }
  for (const auto& [e, t] : view)
    if (!patch.count(e))
      fail(f.name(),
           "has 'view." + std::to_string(e) + "' but no 'patch." + std::to_string(e) + "'");
  if (patch.empty()) fail(f.name(), "has no episode (no tensor patch.{e}; is this a labels file?)");
  for (const auto& [e, pt] : patch) {
    const std::string id = std::to_string(e);
    const auto vt = view.find(e);
    if (vt == view.end()) fail(f.name(), "has 'patch." + id + "' but no 'view." + id + "'");
    if (pt->shape.size() != 2 || pt->shape[0] < 1 || pt->shape[1] != n)
      fail(f.name(), "tensor 'patch." + id + "' has shape " + shape_str(pt->shape) +
                         " but must be [F, N=" + std::to_string(n) + "] with F >= 1 (grids " +
                         format_grids(out.layout) + ")");
    const Index frames = Index(pt->shape[0]);
    if (vt->second->shape != std::vector<std::int64_t>{frames, v})
      fail(f.name(), "tensor 'view." + id + "' has shape " + shape_str(vt->second->shape) +
                         " but must be [F=" + std::to_string(frames) + ", V=" + std::to_string(v) +
                         "] (patch." + id + " has " + std::to_string(frames) + " frames)");
    EpisodeLabels l;
    l.episode = e;
    l.patch = f.matrix<float>("patch." + id);
    l.view = f.matrix<float>("view." + id);
    for (const auto* m : {&l.patch, &l.view})
      if (!((m->array() >= 0.0f) && (m->array() <= 1.0f)).all())
        fail(f.name(), "tensor '" + std::string(m == &l.patch ? "patch." : "view.") + id +
                           "' holds a value outside [0, 1]");
    out.episodes.push_back(std::move(l));
  }
  return out;
}

FeaturesFile FeaturesFile::open(const std::string& path) {
  FeaturesFile out(io::SafetensorsFile::load(path));
  const io::SafetensorsFile& f = out.file_;
  out.layout_ = layout_from_metadata(f);
  const Index n = out.layout_.num_tokens(), v = out.layout_.num_views();
  std::map<Index, const io::TensorInfo*> tokens, cls;
  for (const io::TensorInfo& t : f.tensors()) {
    if (const auto e = episode_of(f.name(), t.name, "tokens")) tokens[*e] = &t;
    if (const auto e = episode_of(f.name(), t.name, "cls")) cls[*e] = &t;
  }
  if (tokens.empty())
    fail(f.name(), "has no episode (no tensor tokens.{e}; is this a features file?)");
  for (const auto& [e, t] : cls)
    if (!tokens.count(e))
      fail(f.name(),
           "has 'cls." + std::to_string(e) + "' but no 'tokens." + std::to_string(e) + "'");
  if (!cls.empty() && cls.size() != tokens.size())
    fail(f.name(), "has CLS rows for " + std::to_string(cls.size()) + " of its " +
                       std::to_string(tokens.size()) +
                       " episodes (give cls.{e} for every episode, or for none)");
  for (const auto& [e, t] : tokens) {
    const std::string id = std::to_string(e);
    if (t->shape.size() != 3 || t->shape[0] < 1 || t->shape[1] != n || t->shape[2] < 1)
      fail(f.name(), "tensor 'tokens." + id + "' has shape " + shape_str(t->shape) +
                         " but must be [F, N=" + std::to_string(n) + ", D] with F, D >= 1 (grids " +
                         format_grids(out.layout_) + ")");
    const Index d = Index(t->shape[2]);
    if (out.token_dim_ != 0 && d != out.token_dim_)
      fail(f.name(), "tensor 'tokens." + id + "' has D=" + std::to_string(d) + " but tokens." +
                         std::to_string(out.episodes_.front()) +
                         " has D=" + std::to_string(out.token_dim_));
    out.token_dim_ = d;
    const Index frames = Index(t->shape[0]);
    if (!cls.empty()) {
      const io::TensorInfo* c = cls.at(e);
      if (c->shape.size() != 3 || c->shape[0] != frames || c->shape[1] != v || c->shape[2] < 1)
        fail(f.name(), "tensor 'cls." + id + "' has shape " + shape_str(c->shape) +
                           " but must be [F=" + std::to_string(frames) +
                           ", V=" + std::to_string(v) + ", D_c] with D_c >= 1");
      const Index dc = Index(c->shape[2]);
      if (out.cls_dim_ != 0 && dc != out.cls_dim_)
        fail(f.name(), "tensor 'cls." + id + "' has D_c=" + std::to_string(dc) + " but cls." +
                           std::to_string(out.episodes_.front()) +
                           " has D_c=" + std::to_string(out.cls_dim_));
      out.cls_dim_ = dc;
    }
    out.episodes_.push_back(e);
    out.frames_[e] = frames;
  }
  return out;
}

Index FeaturesFile::frames(Index e) const {
  const auto it = frames_.find(e);
  BFA_CHECK(it != frames_.end(), name(), " has no episode ", e, " (no tensor tokens.", e, ")");
  return it->second;
}

RowMatrixX<float> FeaturesFile::tokens(Index e) const {
  const Index frames = this->frames(e);
  RowMatrixX<float> out(frames * layout_.num_tokens(), token_dim_);
  file_.view("tokens." + std::to_string(e)).copy_to(out.data());
  return out;
}

RowMatrixX<float> FeaturesFile::cls(Index e) const {
  const Index frames = this->frames(e);
  if (cls_dim_ == 0) return {};
  RowMatrixX<float> out(frames * layout_.num_views(), cls_dim_);
  file_.view("cls." + std::to_string(e)).copy_to(out.data());
  return out;
}

void check_agreement(const FeaturesFile& features, const LabelsFile& labels) {
  const std::string& fn = features.name();
  const std::string& ln = labels.name;
  BFA_CHECK(features.layout() == labels.layout, fn, " has grids ", format_grids(features.layout()),
            " (N=", features.layout().num_tokens(), ", V=", features.layout().num_views(), ") but ",
            ln, " has grids ", format_grids(labels.layout), " (N=", labels.layout.num_tokens(),
            ", V=", labels.layout.num_views(), ")");
  std::map<Index, Index> label_frames;
  for (const EpisodeLabels& e : labels.episodes) label_frames[e.episode] = e.num_frames();
  for (const Index e : features.episodes())
    BFA_CHECK(label_frames.count(e), "episode ", e, " is in ", fn, " but not in ", ln);
  for (const auto& [e, frames] : label_frames) {
    BFA_CHECK(features.has_episode(e), "episode ", e, " is in ", ln, " but not in ", fn);
    BFA_CHECK(features.frames(e) == frames, "episode ", e, " has ", features.frames(e),
              " frames in ", fn, " but ", frames, " in ", ln);
  }
}

}  // namespace bfa::cli
