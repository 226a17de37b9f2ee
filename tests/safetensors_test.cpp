// Tests for bfa/io/safetensors.hpp: writer -> reader round trips, the exact bytes the
// writer produces, hand-built files in the reference layout, and the malformed corpus in
// tests/data/malformed (every file refused with a message naming its rule).

#include "bfa/io/safetensors.hpp"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <ostream>
#include <set>
#include <string>
#include <vector>

namespace bfa::io {
// Readable parameter names in gtest output ("F16" rather than a byte dump).
void PrintTo(Dtype dtype, std::ostream* os) {
  *os << dtype_name(dtype);
}
}  // namespace bfa::io

namespace {

namespace fs = std::filesystem;
using bfa::FormatError;
using bfa::IoError;
using bfa::io::Dtype;
using bfa::io::LoadOptions;
using bfa::io::SafetensorsFile;
using bfa::io::SafetensorsWriter;
using Bytes = std::vector<std::uint8_t>;

/// A file image built by hand: little-endian length, header, data. `pad` adds spaces to a
/// multiple of 8 as the reference writer does.
Bytes image(std::string header, const Bytes& data = {}, bool pad = true) {
  if (pad) header.append((8 - header.size() % 8) % 8, ' ');
  Bytes out;
  const std::uint64_t n = header.size();
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::uint8_t>(n >> (8 * i)));
  out.insert(out.end(), header.begin(), header.end());
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

template <class T>
void append(Bytes& out, T value) {
  std::uint8_t b[sizeof(T)];
  std::memcpy(b, &value, sizeof(T));
  out.insert(out.end(), b, b + sizeof(T));
}

Bytes floats(std::initializer_list<float> values) {
  Bytes out;
  for (float v : values) append(out, v);
  return out;
}

std::uint64_t header_length(const Bytes& file) {
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | file[static_cast<std::size_t>(i)];
  return n;
}

std::string header_text(const Bytes& file) {
  return std::string(file.begin() + 8, file.begin() + 8 + static_cast<long>(header_length(file)));
}

Bytes read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

fs::path temp_dir() {
  const char* env = std::getenv("BFA_TEST_TMP");
  fs::path dir = env != nullptr && *env ? fs::path(env) : fs::path(::testing::TempDir());
  dir /= "safetensors_test";
  fs::create_directories(dir);
  return dir;
}

/// Reads every element of every tensor through every accessor (what a caller may do).
void touch_everything(const SafetensorsFile& f) {
  for (const auto& t : f.tensors()) {
    const auto v = f.view(t.name);
    double sum = 0;
    for (std::int64_t i = 0; i < v.numel(); ++i) sum += v.at(i);
    const auto mf = f.matrix<float>(t.name);
    const auto md = f.matrix<double>(t.name);
    EXPECT_EQ(mf.size(), v.numel());
    EXPECT_EQ(md.size(), v.numel());
    (void)sum;
  }
}

/// Expects `fn` to throw FormatError whose message contains every needle.
template <class Fn>
::testing::AssertionResult throws_format_error(Fn&& fn,
                                               std::initializer_list<std::string> needles) {
  try {
    fn();
  } catch (const FormatError& e) {
    const std::string what = e.what();
    for (const auto& n : needles) {
      if (what.find(n) == std::string::npos) {
        return ::testing::AssertionFailure() << "message \"" << what << "\" lacks \"" << n << "\"";
      }
    }
    return ::testing::AssertionSuccess();
  } catch (const std::exception& e) {
    return ::testing::AssertionFailure() << "threw a non-FormatError: " << e.what();
  }
  return ::testing::AssertionFailure() << "did not throw";
}

// --- dtypes -----------------------------------------------------------------------------

TEST(SafetensorsDtype, NamesAndSizes) {
  EXPECT_STREQ(bfa::io::dtype_name(Dtype::F16), "F16");
  EXPECT_STREQ(bfa::io::dtype_name(Dtype::BF16), "BF16");
  EXPECT_STREQ(bfa::io::dtype_name(Dtype::F32), "F32");
  EXPECT_STREQ(bfa::io::dtype_name(Dtype::F64), "F64");
  EXPECT_EQ(bfa::io::dtype_size(Dtype::F16), 2u);
  EXPECT_EQ(bfa::io::dtype_size(Dtype::BF16), 2u);
  EXPECT_EQ(bfa::io::dtype_size(Dtype::F32), 4u);
  EXPECT_EQ(bfa::io::dtype_size(Dtype::F64), 8u);
  EXPECT_STREQ(bfa::io::dtype_name(Dtype::I64), "I64");
  EXPECT_EQ(bfa::io::dtype_size(Dtype::I64), 8u);
}

// --- writer bytes -----------------------------------------------------------------------

TEST(SafetensorsWriter, PadsTheHeaderWithSpacesToAMultipleOf8) {
  SafetensorsWriter w;
  const float a[] = {1.0f, 2.0f};
  w.add_matrix("a", a, {2});
  const Bytes b = w.to_bytes();
  // 54 bytes of JSON + 2 spaces.
  ASSERT_EQ(header_length(b), 56u);
  EXPECT_EQ(header_text(b), R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}  )");
  ASSERT_EQ(b.size(), 8u + 56u + 8u);
  EXPECT_EQ(Bytes(b.begin() + 64, b.end()), floats({1.0f, 2.0f}));
}

TEST(SafetensorsWriter, EmptyWriterWritesAnEmptyObject) {
  const Bytes b = SafetensorsWriter().to_bytes();
  EXPECT_EQ(b, image("{}"));
  EXPECT_EQ(header_text(b), "{}      ");
  const auto f = SafetensorsFile::from_memory(b);
  EXPECT_TRUE(f.tensors().empty());
  EXPECT_TRUE(f.metadata().empty());
}

TEST(SafetensorsWriter, MetadataFirstThenTensorsInInsertionOrder) {
  SafetensorsWriter w;
  const double wv[] = {1.0, -2.0};
  const double bv[] = {0.25};
  w.add_matrix("w", wv, {2, 1}, Dtype::F16);
  w.add_matrix("b", bv, {1}, Dtype::F64);
  w.set_metadata("activation", "gelu");
  const Bytes b = w.to_bytes();
  const std::string json = R"({"__metadata__":{"activation":"gelu"},)"
                           R"("w":{"dtype":"F16","shape":[2,1],"data_offsets":[0,4]},)"
                           R"("b":{"dtype":"F64","shape":[1],"data_offsets":[4,12]}})";
  ASSERT_EQ(json.size(), 147u);
  EXPECT_EQ(header_text(b), json + "     ");
  // Data: w as two halves (0x3c00 = 1, 0xc000 = -2), then b as a double.
  Bytes data = {0x00, 0x3c, 0x00, 0xc0};
  append(data, 0.25);
  EXPECT_EQ(Bytes(b.begin() + 8 + 152, b.end()), data);
}

TEST(SafetensorsWriter, RefusesBadArguments) {
  SafetensorsWriter w;
  const float one = 1.0f;
  w.add("a", Dtype::F32, {1}, &one);
  EXPECT_THROW(w.add("a", Dtype::F32, {1}, &one), bfa::InvalidArgument);
  EXPECT_THROW(w.add("__metadata__", Dtype::F32, {1}, &one), bfa::InvalidArgument);
  EXPECT_THROW(w.add("neg", Dtype::F32, {-1}, &one), bfa::InvalidArgument);
  EXPECT_THROW(w.add("null", Dtype::F32, {1}, nullptr), bfa::InvalidArgument);
  EXPECT_THROW(w.add("huge", Dtype::F32, {1LL << 40, 1LL << 40}, &one), bfa::InvalidArgument);
  EXPECT_THROW(w.add("\xff", Dtype::F32, {1}, &one), bfa::InvalidArgument);
  EXPECT_THROW(w.set_metadata("k", "\xc0\xaf"), bfa::InvalidArgument);
  // A zero-size tensor needs no data.
  EXPECT_NO_THROW(w.add("empty", Dtype::F32, {0, 3}, nullptr));
}

TEST(SafetensorsWriter, WriteToAMissingDirectoryIsAnIoError) {
  SafetensorsWriter w;
  const std::string path = (temp_dir() / "no-such-dir" / "x.safetensors").string();
  EXPECT_THROW(w.write(path), IoError);
}

// --- round trips ------------------------------------------------------------------------

class SafetensorsRoundTrip : public ::testing::TestWithParam<Dtype> {};

TEST_P(SafetensorsRoundTrip, ValuesSurviveInEveryDtype) {
  const Dtype dt = GetParam();
  // Exactly representable in F16 and BF16 (8 significant bits, small exponents).
  const std::vector<double> values = {0.0, 1.0, -2.0, 0.5, 1024.0, -0.25, 3.0, 96.0};
  SafetensorsWriter w;
  w.add_matrix("x", values.data(), {2, 4}, dt);
  const auto f = SafetensorsFile::from_memory(w.to_bytes(), "round-trip");
  const auto& t = f.at("x");
  EXPECT_EQ(t.dtype, dt);
  EXPECT_EQ(t.shape, (std::vector<std::int64_t>{2, 4}));
  EXPECT_EQ(t.numel(), 8);
  EXPECT_EQ(t.end - t.begin, 8 * bfa::io::dtype_size(dt));
  const auto md = f.matrix<double>("x");
  const auto mf = f.matrix<float>("x");
  ASSERT_EQ(md.rows(), 2);
  ASSERT_EQ(md.cols(), 4);
  for (int i = 0; i < 8; ++i) {
    EXPECT_EQ(md(i / 4, i % 4), values[static_cast<std::size_t>(i)]);
    EXPECT_EQ(mf(i / 4, i % 4), static_cast<float>(values[static_cast<std::size_t>(i)]));
    EXPECT_EQ(f.view("x").at(i), values[static_cast<std::size_t>(i)]);
  }
}

TEST_P(SafetensorsRoundTrip, RoundsLikeEigen) {
  const Dtype dt = GetParam();
  const float values[] = {0.1f, -3.14159f, 65504.0f, 1e-3f};
  SafetensorsWriter w;
  w.add_matrix("x", values, {4}, dt);
  const auto f = SafetensorsFile::from_memory(w.to_bytes());
  std::vector<float> back(4);
  f.view("x").copy_to(back.data());
  for (int i = 0; i < 4; ++i) {
    float expected = values[i];
    if (dt == Dtype::F16) expected = static_cast<float>(Eigen::half(values[i]));
    if (dt == Dtype::BF16) expected = static_cast<float>(Eigen::bfloat16(values[i]));
    EXPECT_EQ(back[static_cast<std::size_t>(i)], expected) << "element " << i;
  }
}

INSTANTIATE_TEST_SUITE_P(AllDtypes, SafetensorsRoundTrip,
                         ::testing::Values(Dtype::F16, Dtype::BF16, Dtype::F32, Dtype::F64),
                         [](const auto& info) { return bfa::io::dtype_name(info.param); });

TEST(SafetensorsRoundTripMisc, RawBytesMetadataZeroSizeAndScalar) {
  SafetensorsWriter w;
  const std::uint16_t halves[] = {0x3c00, 0xbc00, 0x7c00};  // 1, -1, +inf
  w.add("h", Dtype::F16, {3}, halves);
  w.add("empty", Dtype::F32, {0, 7}, nullptr);
  const double pi = 3.25;
  w.add("s", Dtype::F64, {}, &pi);
  w.set_metadata("format", "pt");
  w.set_metadata("activation", "relu");
  w.set_metadata("activation", "gelu");  // replaces
  const auto f = SafetensorsFile::from_memory(w.to_bytes(), "misc");
  EXPECT_EQ(f.metadata(),
            (std::map<std::string, std::string>{{"activation", "gelu"}, {"format", "pt"}}));
  ASSERT_EQ(f.tensors().size(), 3u);
  const auto h = f.view("h");
  EXPECT_EQ(h.at(0), 1.0);
  EXPECT_EQ(h.at(1), -1.0);
  EXPECT_TRUE(std::isinf(h.at(2)));
  const auto& e = f.at("empty");
  EXPECT_EQ(e.numel(), 0);
  EXPECT_EQ(e.begin, e.end);
  const auto em = f.matrix<float>("empty");
  EXPECT_EQ(em.rows(), 0);
  EXPECT_EQ(em.cols(), 7);
  const auto& s = f.at("s");
  EXPECT_TRUE(s.shape.empty());
  EXPECT_EQ(s.numel(), 1);
  const auto sm = f.matrix<double>("s");
  ASSERT_EQ(sm.rows(), 1);
  ASSERT_EQ(sm.cols(), 1);
  EXPECT_EQ(sm(0, 0), 3.25);
}

TEST(SafetensorsRoundTripMisc, IndicesAreStoredAsI64Exactly) {
  // Beyond 2^53 a double cannot hold every integer; I64 keeps them exact.
  const std::vector<std::int64_t> kept = {0, 7, 767, -1, (std::int64_t(1) << 53) + 1};
  SafetensorsWriter w;
  w.add_indices("kept", kept.data(), {5});
  const auto f = SafetensorsFile::from_memory(w.to_bytes(), "kept.safetensors");
  EXPECT_EQ(f.at("kept").dtype, Dtype::I64);
  EXPECT_EQ(f.at("kept").end - f.at("kept").begin, 40u);
  EXPECT_EQ(f.indices("kept"), kept);
  // The float accessors convert I64 as well (exact up to 2^53).
  EXPECT_EQ(f.matrix<double>("kept")(2, 0), 767.0);
  EXPECT_EQ(f.view("kept").at(3), -1.0);
  // The bytes are little-endian int64 as written.
  const Bytes b = w.to_bytes();
  const std::string header(b.begin() + 8, b.end() - 40);
  EXPECT_NE(header.find("\"kept\":{\"dtype\":\"I64\",\"shape\":[5],\"data_offsets\":[0,40]}"),
            std::string::npos)
      << header;
  // add_matrix stores floating-point dtypes only.
  const double d[] = {1.0};
  EXPECT_THROW(w.add_matrix("x", d, {1}, Dtype::I64), bfa::InvalidArgument);
}

TEST(SafetensorsRoundTripMisc, IndicesReadFromFloatFilesWhenIntegral) {
  // Files written before I64 (bfa prune --output stored `kept` as F64).
  const double old_kept[] = {3, 0, 12};
  const double bad[] = {1, 2.5};
  SafetensorsWriter w;
  w.add_matrix("kept", old_kept, {3}, Dtype::F64);
  w.add_matrix("bad", bad, {2}, Dtype::F32);
  const auto f = SafetensorsFile::from_memory(w.to_bytes(), "old.safetensors");
  EXPECT_EQ(f.indices("kept"), (std::vector<std::int64_t>{3, 0, 12}));
  EXPECT_TRUE(throws_format_error(
      [&] { f.indices("bad"); },
      {"old.safetensors: tensor 'bad' (F32) holds 2.5 at element 1", "not an index"}));
  EXPECT_TRUE(throws_format_error([&] { f.indices("none"); }, {"old.safetensors", "'none'"}));
}

TEST(SafetensorsRoundTripMisc, ThroughAFile) {
  const std::string path = (temp_dir() / "round-trip.safetensors").string();
  SafetensorsWriter w;
  std::vector<float> weight(6 * 5);
  for (std::size_t i = 0; i < weight.size(); ++i) weight[i] = 0.5f * static_cast<float>(i) - 3;
  w.add_matrix("intra.0.weight", weight.data(), {6, 5});
  const float bias[] = {1, 2, 3, 4, 5, 6};
  w.add_matrix("intra.0.bias", bias, {6}, Dtype::BF16);
  w.set_metadata("activation", "gelu");
  w.write(path);
  EXPECT_EQ(read_all(path), w.to_bytes());

  const auto f = SafetensorsFile::load(path);
  EXPECT_EQ(f.name(), path);
  EXPECT_EQ(f.metadata().at("activation"), "gelu");
  const auto m = f.matrix<float>("intra.0.weight");
  ASSERT_EQ(m.rows(), 6);
  ASSERT_EQ(m.cols(), 5);
  for (Eigen::Index r = 0; r < 6; ++r)
    for (Eigen::Index c = 0; c < 5; ++c)
      EXPECT_EQ(m(r, c), weight[static_cast<std::size_t>(r * 5 + c)]);
  // A 1-D tensor is a column (a bias of y = W x + b).
  const auto b = f.matrix<double>("intra.0.bias");
  ASSERT_EQ(b.rows(), 6);
  ASSERT_EQ(b.cols(), 1);
  EXPECT_EQ(b(5, 0), 6.0);
  // The writer replaces an existing file.
  SafetensorsWriter().write(path);
  EXPECT_TRUE(SafetensorsFile::load(path).tensors().empty());
}

// --- reading hand-built files -----------------------------------------------------------

TEST(SafetensorsReader, ReadsTheReferenceLayoutUnaligned) {
  // As a PyTorch save_file writes it (metadata, then tensors sorted by name), but with the
  // header left unpadded so the data starts at an odd offset.
  const std::string header =
      R"({"__metadata__":{"format":"pt"},"bias":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
      R"("weight":{"dtype":"F32","shape":[2,3],"data_offsets":[8,32]}})";
  ASSERT_NE((8 + header.size()) % 4, 0u);
  Bytes data = floats({0.5f, -0.5f});
  const Bytes w = floats({1, 2, 3, 4, 5, 6});
  data.insert(data.end(), w.begin(), w.end());
  const auto f = SafetensorsFile::from_memory(image(header, data, /*pad=*/false), "ref");
  ASSERT_EQ(f.tensors().size(), 2u);
  EXPECT_EQ(f.tensors()[0].name, "bias");
  EXPECT_EQ(f.tensors()[1].name, "weight");
  EXPECT_EQ(f.metadata().at("format"), "pt");
  const auto v = f.view("weight");
  EXPECT_NE(reinterpret_cast<std::uintptr_t>(v.data()) % alignof(float), 0u);
  EXPECT_EQ(v.size_bytes(), 24u);
  EXPECT_EQ(v.at(4), 5.0);
  const auto m = f.matrix<float>("weight");
  EXPECT_EQ(m(1, 2), 6.0f);
  EXPECT_EQ(f.matrix<double>("bias")(1, 0), -0.5);
}

TEST(SafetensorsReader, TensorsComeInOffsetOrder) {
  const std::string header = R"({"second":{"dtype":"F32","shape":[1],"data_offsets":[4,8]},)"
                             R"("first":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})";
  const auto f = SafetensorsFile::from_memory(image(header, floats({1, 2})));
  ASSERT_EQ(f.tensors().size(), 2u);
  EXPECT_EQ(f.tensors()[0].name, "first");
  EXPECT_EQ(f.tensors()[1].name, "second");
  EXPECT_EQ(f.view("second").at(0), 2.0);
}

TEST(SafetensorsReader, AcceptsJsonWhitespaceInsideAndSpacesAfter) {
  const std::string header =
      "{\n  \"a\" : {\n\t\"dtype\": \"F64\",\r\n \"shape\": [ ],\n \"data_offsets\": [ 0 , 8 "
      "]\n}\n}"
      "           ";
  Bytes data;
  append(data, 2.5);
  const auto f = SafetensorsFile::from_memory(image(header, data, /*pad=*/false));
  EXPECT_EQ(f.view("a").at(0), 2.5);
}

TEST(SafetensorsReader, EmptyObjectIsAValidEmptyFile) {
  EXPECT_TRUE(SafetensorsFile::from_memory(image("{}", {}, /*pad=*/false)).tensors().empty());
  EXPECT_TRUE(SafetensorsFile::from_memory(image(R"({"__metadata__":{}})")).metadata().empty());
}

TEST(SafetensorsReader, ZeroSizeTensorsMayShareAnOffset) {
  const std::string header = R"({"z1":{"dtype":"F32","shape":[0],"data_offsets":[0,0]},)"
                             R"("a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                             R"("z2":{"dtype":"BF16","shape":[3,0],"data_offsets":[0,0]},)"
                             R"("z3":{"dtype":"F16","shape":[0,9],"data_offsets":[4,4]}})";
  const auto f = SafetensorsFile::from_memory(image(header, floats({7})));
  ASSERT_EQ(f.tensors().size(), 4u);
  // Ties keep header order; the zero-size tensors at 0 come before the one that ends at 4.
  EXPECT_EQ(f.tensors()[0].name, "z1");
  EXPECT_EQ(f.tensors()[1].name, "z2");
  EXPECT_EQ(f.tensors()[2].name, "a");
  EXPECT_EQ(f.tensors()[3].name, "z3");
  const auto z2 = f.matrix<float>("z2");
  EXPECT_EQ(z2.rows(), 3);
  EXPECT_EQ(z2.cols(), 0);
  touch_everything(f);
}

TEST(SafetensorsReader, MatrixFoldsTrailingAxes) {
  SafetensorsWriter w;
  std::vector<float> tokens(2 * 3 * 4);
  for (std::size_t i = 0; i < tokens.size(); ++i) tokens[i] = static_cast<float>(i);
  w.add_matrix("tokens.0", tokens.data(), {2, 3, 4}, Dtype::F16);
  const auto f = SafetensorsFile::from_memory(w.to_bytes());
  const auto m = f.matrix<float>("tokens.0");
  ASSERT_EQ(m.rows(), 2);
  ASSERT_EQ(m.cols(), 12);
  EXPECT_EQ(m(1, 11), 23.0f);
  EXPECT_EQ(m(1, 0), 12.0f);
}

TEST(SafetensorsReader, MissingTensorNamesFileAndTensor) {
  const auto f = SafetensorsFile::from_memory(SafetensorsWriter().to_bytes(), "heads.safetensors");
  EXPECT_EQ(f.find("intra.0.weight"), nullptr);
  EXPECT_TRUE(throws_format_error([&] { f.at("intra.0.weight"); },
                                  {"heads.safetensors", "'intra.0.weight'"}));
  EXPECT_TRUE(throws_format_error([&] { f.view("x"); }, {"heads.safetensors", "'x'"}));
  EXPECT_TRUE(throws_format_error([&] { f.matrix<float>("x"); }, {"'x'"}));
}

TEST(SafetensorsReader, ViewAtChecksTheIndex) {
  SafetensorsWriter w;
  const float v[] = {1, 2};
  w.add_matrix("v", v, {2});
  const auto f = SafetensorsFile::from_memory(w.to_bytes());
  EXPECT_THROW(f.view("v").at(2), std::out_of_range);
  EXPECT_THROW(f.view("v").at(-1), std::out_of_range);
}

TEST(SafetensorsReader, ViewsSurviveAMove) {
  const std::string path = (temp_dir() / "move.safetensors").string();
  SafetensorsWriter w;
  const float v[] = {4, 5, 6};
  w.add_matrix("v", v, {3});
  w.write(path);
  auto mapped = SafetensorsFile::load(path);
  const auto view = mapped.view("v");
  SafetensorsFile moved = std::move(mapped);
  EXPECT_EQ(view.at(2), 6.0);
  EXPECT_EQ(moved.view("v").data(), view.data());

  auto owned = SafetensorsFile::from_memory(w.to_bytes());
  const auto view2 = owned.view("v");
  SafetensorsFile moved2 = std::move(owned);
  moved = std::move(moved2);
  EXPECT_EQ(view2.at(0), 4.0);
}

TEST(SafetensorsReader, SizeMismatchMessage) {
  const std::string header = R"({"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})";
  try {
    SafetensorsFile::from_memory(image(header, floats({1, 2})), "x.safetensors");
    FAIL() << "accepted";
  } catch (const FormatError& e) {
    EXPECT_STREQ(e.what(), "x.safetensors: tensor 'a' has 8 bytes but shape [3] x F32 needs 12");
  }
}

TEST(SafetensorsReader, MessagesAreOneLineAndBounded) {
  // Names come from the file: control characters are escaped and long names cut, so an
  // error stays one readable line.
  const std::string name = "line1\\nline2" + std::string(5000, 'x');
  const std::string header = "{\"" + name + R"(":{"dtype":"Q7","shape":[1],"data_offsets":[0,4]}})";
  try {
    SafetensorsFile::from_memory(image(header, floats({1})), "long.safetensors");
    FAIL() << "accepted";
  } catch (const FormatError& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.find('\n'), std::string::npos) << what;
    EXPECT_LT(what.size(), 300u) << what;
    EXPECT_NE(what.find("'line1\\x0aline2xxx"), std::string::npos) << what;
    EXPECT_NE(what.find("(5011 bytes)"), std::string::npos) << what;
  }
}

TEST(SafetensorsReader, HeaderCapIsConfigurable) {
  const Bytes b = image("{}");  // header length 8
  LoadOptions tight;
  tight.max_header_bytes = 7;
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(b, "cap", tight); },
                                  {"cap: header length 8 exceeds the cap of 7"}));
  tight.max_header_bytes = 8;
  EXPECT_NO_THROW(SafetensorsFile::from_memory(b, "cap", tight));
}

TEST(SafetensorsReader, HugeHeaderLengthIsCheckedWithoutWrapping) {
  // With no cap, 8 + (2^64 - 1) would wrap to 7; the check must not.
  Bytes b(8, 0xff);
  b.insert(b.end(), {'{', '}'});
  LoadOptions no_cap;
  no_cap.max_header_bytes = std::numeric_limits<std::size_t>::max();
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(b, "x.safetensors", no_cap); },
                                  {"x.safetensors: header length 18446744073709551615 exceeds "
                                   "the file (10 bytes)"}));
}

TEST(SafetensorsReader, TextAndRandomBytesAreNotSafetensorsFiles) {
  // What a user passes by mistake (a box file, a PNG, random bytes) is named as such, not
  // by the header length its first 8 bytes happen to spell.
  const std::string text = "# episode frame view kind x0 y0 x1 y1\n0 12 0 object 1 2 3 4\n";
  EXPECT_TRUE(throws_format_error(
      [&] { SafetensorsFile::from_memory(Bytes(text.begin(), text.end()), "boxes.txt"); },
      {"boxes.txt: not a safetensors file: its first 8 bytes, read as the header length, give "
       "7237130022902112291, more than the file's 60 bytes, and no JSON header ('{') follows "
       "them"}));
  std::uint64_t state = 12345;  // a fixed LCG: the same bytes on every run
  for (int round = 0; round < 64; ++round) {
    Bytes b(9 + std::size_t(round) * 37);
    for (auto& x : b) {
      state = state * 6364136223846793005ULL + 1442695040888963407ULL;
      x = std::uint8_t(state >> 56);
    }
    if (b[8] == '{') b[8] = 'x';
    b[7] |= 0x01;  // a length of at least 2^56: beyond any file here and the default cap
    EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(b, "random.bin"); },
                                    {"random.bin: not a safetensors file"}))
        << "round " << round;
  }
  // Exactly 8 bytes of length and nothing after: no header follows either.
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(Bytes{5, 0, 0, 0, 0, 0, 0, 0},
                                                                     "eight"); },
                                  {"eight: not a safetensors file", "give 5, more than the file's 8 bytes"}));
  // A length above the cap that the file could hold, text after it: above the cap is said.
  Bytes capped(8, 0);
  capped[0] = 9;
  capped.insert(capped.end(), 9, 'a');
  LoadOptions tight;
  tight.max_header_bytes = 8;
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(capped, "t", tight); },
                                  {"t: not a safetensors file", "give 9, above the cap of 8"}));
  // A header that does start with '{' keeps the precise messages: too large for the cap,
  // or longer than the file (a truncated file).
  Bytes big(8, 0);
  big[0] = 9;
  big.push_back('{');
  big.insert(big.end(), 8, ' ');
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(big, "big", tight); },
                                  {"big: header length 9 exceeds the cap of 8"}));
  Bytes cut(8, 0);
  cut[0] = 200;
  cut.insert(cut.end(), {'{', '}'});
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::from_memory(cut, "cut"); },
                                  {"cut: header length 200 exceeds the file (10 bytes)"}));
}

TEST(SafetensorsReader, LoadFailuresAreIoErrors) {
  const fs::path dir = temp_dir();
  EXPECT_THROW(SafetensorsFile::load((dir / "does-not-exist.safetensors").string()), IoError);
  EXPECT_THROW(SafetensorsFile::load(dir.string()), IoError);
  const std::string empty = (dir / "empty.safetensors").string();
  std::ofstream(empty, std::ios::binary).close();
  EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::load(empty); }, {empty, "0 bytes"}));
}

/// A valid file with every dtype, a scalar and a zero-size tensor, unpadded.
Bytes mixed_file() {
  SafetensorsWriter w;
  const double vals[] = {1.5, -2.0, 0.125, 8.0, 3.0, -1.0};
  w.add_matrix("f16", vals, {2, 3}, Dtype::F16);
  w.add_matrix("bf16", vals, {3, 2}, Dtype::BF16);
  w.add_matrix("f32", vals, {6}, Dtype::F32);
  w.add_matrix("f64", vals, {1, 2, 3}, Dtype::F64);
  w.add_matrix("scalar", vals, {}, Dtype::F32);
  w.add_matrix("empty", vals, {0, 4}, Dtype::F64);
  w.set_metadata("activation", "gelu");
  return w.to_bytes();
}

TEST(SafetensorsReader, EveryTruncationIsRefused) {
  const Bytes full = mixed_file();
  ASSERT_NO_THROW(touch_everything(SafetensorsFile::from_memory(full)));
  for (std::size_t n = 0; n < full.size(); ++n) {
    const Bytes cut(full.begin(), full.begin() + static_cast<long>(n));
    EXPECT_THROW(SafetensorsFile::from_memory(cut, "cut"), FormatError) << "length " << n;
  }
}

TEST(SafetensorsReader, EverySingleByteChangeIsRefusedOrSafe) {
  // Under the sanitizers this is a small deterministic fuzzer: any byte, any of a few
  // structurally interesting values, and the reader either refuses or reads in bounds.
  const Bytes full = mixed_file();
  const std::uint8_t probes[] = {0x00, 0xff, '"', '-', '9', '0', '[', ']', '{', ',', ' ', '.'};
  int accepted = 0;
  for (std::size_t i = 0; i < full.size(); ++i) {
    for (std::uint8_t p : probes) {
      Bytes b = full;
      if (b[i] == p) continue;
      b[i] = p;
      try {
        const auto f = SafetensorsFile::from_memory(std::move(b), "mutant");
        touch_everything(f);
        ++accepted;
      } catch (const FormatError&) {
      }
    }
  }
  // Changes inside the data section, digits of values that stay consistent, etc.
  EXPECT_GT(accepted, 0);
}

// --- the malformed corpus ---------------------------------------------------------------

struct CorpusCase {
  const char* file;
  const char* needle;  ///< substring of the message that names the rule
};

// One entry per file in tests/data/malformed (README.md lists the rule each breaks).
const CorpusCase kCorpus[] = {
    {"too-short.safetensors", "fewer than the 8 of the header length"},
    {"empty-file.safetensors", "file has 0 bytes, fewer than the 8"},
    {"header-over-cap.safetensors", "header length 200000000 exceeds the cap of 100000000"},
    {"header-beyond-file.safetensors", "header length 1000 exceeds the file (68 bytes)"},
    {"header-length-max.safetensors", "header length 18446744073709551615 exceeds the cap"},
    {"empty-header.safetensors", "header is empty"},
    {"bad-utf8.safetensors", "header is not valid UTF-8 (byte 0xff at header byte 3)"},
    {"bad-utf8-overlong.safetensors", "header is not valid UTF-8 (byte 0xc0"},
    {"bad-utf8-surrogate.safetensors", "header is not valid UTF-8 (byte 0xed"},
    {"bad-utf8-truncated.safetensors", "header is not valid UTF-8 (byte 0xe2"},
    {"unpaired-surrogate-escape.safetensors", "header is not valid JSON"},
    {"control-char.safetensors", "header is not valid JSON"},
    {"invalid-json.safetensors", "header is not valid JSON"},
    {"not-object.safetensors", "header is not a JSON object (its root is an array)"},
    {"not-object-string.safetensors", "header is not a JSON object (its root is a string)"},
    {"leading-whitespace.safetensors", "header starts with byte 0x20; it must start with '{'"},
    {"trailing-garbage.safetensors", "data after the JSON object"},
    {"trailing-second-object.safetensors", "data after the JSON object"},
    {"trailing-newline.safetensors", "data after the JSON object (byte 0x0a)"},
    {"trailing-nul.safetensors", "header has a NUL byte at header byte 2"},
    {"nul-hides-garbage.safetensors", "header has a NUL byte at header byte 26"},
    {"utf8-bom.safetensors", "header starts with byte 0xef; it must start with '{'"},
    {"negative-integer.safetensors", "shape entry -1 is a negative integer"},
    {"negative-zero.safetensors", "shape entry -0 is a negative integer"},
    {"negative-offset.safetensors", "data_offsets entry -4 is a negative integer"},
    {"fractional-integer.safetensors", "shape entry 2.5 is not an integer literal"},
    {"float-integer.safetensors", "data_offsets entry 4.0 is not an integer literal"},
    {"exponent-integer.safetensors", "shape entry 1e0 is not an integer literal"},
    {"huge-integer.safetensors", "entry 18446744073709551616 does not fit in 64 bits"},
    {"shape-entry-over-int64.safetensors", "shape entry 9223372036854775808 exceeds 2^63 - 1"},
    {"unknown-dtype.safetensors", "unknown dtype 'Q7'"},
    {"unsupported-dtype.safetensors", "dtype I32 is not supported (F16, BF16, F32, F64, I64 are)"},
    {"three-offsets.safetensors", "must have exactly two entries [begin, end], found 3"},
    {"one-offset.safetensors", "must have exactly two entries [begin, end], found 1"},
    {"shape-overflow.safetensors",
     "element count of shape [4294967296, 4294967296, 4] overflows 64 bits"},
    {"shape-overflow-with-zero.safetensors", "element count of shape [0, 4294967296"},
    {"byte-size-overflow.safetensors", "byte size of shape [4611686018427387904] x F32 overflows"},
    {"size-mismatch.safetensors", "tensor 'a' has 8 bytes but shape [3] x F32 needs 12"},
    {"reversed-offsets.safetensors", "data_offsets [8, 0] are reversed"},
    {"offsets-past-end.safetensors", "run past the end of the data section (4 bytes)"},
    {"hole.safetensors", "hole in the data section: bytes [4, 8)"},
    {"overlap.safetensors", "tensor 'b' (bytes [4, 12)) overlaps tensor 'a' (bytes [0, 8))"},
    {"overlap-same-range.safetensors", "overlaps tensor 'a'"},
    {"zero-size-inside-tensor.safetensors", "tensor 'z' (bytes [4, 4)) overlaps tensor 'a'"},
    {"first-offset-nonzero.safetensors", "starts at byte 4; the data must start at 0"},
    {"trailing-bytes.safetensors", "the tensors end at byte 4 but the data section has 8 bytes"},
    {"data-without-tensors.safetensors", "(8 trailing bytes)"},
    {"duplicate-names.safetensors", "duplicate tensor name 'a'"},
    {"duplicate-metadata.safetensors", "duplicate key '__metadata__'"},
    {"duplicate-metadata-key.safetensors", "__metadata__ has a duplicate key 'k'"},
    {"duplicate-field.safetensors", "tensor 'a' has a duplicate field 'dtype'"},
    {"missing-dtype.safetensors", "tensor 'a' is missing 'dtype'"},
    {"missing-shape.safetensors", "tensor 'a' is missing 'shape'"},
    {"missing-offsets.safetensors", "tensor 'a' is missing 'data_offsets'"},
    {"unknown-field.safetensors", "tensor 'a' has an unknown field 'stride'"},
    {"tensor-not-object.safetensors", "tensor 'a' must be a JSON object, found an array"},
    {"dtype-not-string.safetensors", "dtype must be a string, found a number"},
    {"shape-not-array.safetensors", "shape must be an array of unsigned integers, found a number"},
    {"shape-nested-array.safetensors", "shape entries must be unsigned integers, found an array"},
    {"shape-string-entry.safetensors", "shape entries must be unsigned integers, found a string"},
    {"metadata-not-object.safetensors",
     "__metadata__ must be an object of strings, found a string"},
    {"metadata-null.safetensors", "__metadata__ must be an object of strings, found null"},
    {"metadata-value-not-string.safetensors",
     "__metadata__ value for 'epoch' must be a string, found a number"},
    {"deep-nesting.safetensors", "__metadata__ value for 'k' must be a string, found an array"},
};

fs::path corpus_dir() {
  return fs::path(BFA_TEST_DATA_DIR) / "malformed";
}

TEST(SafetensorsCorpus, EveryFileIsRefusedNamingItsRule) {
  for (const auto& c : kCorpus) {
    SCOPED_TRACE(c.file);
    const std::string path = (corpus_dir() / c.file).string();
    ASSERT_TRUE(fs::exists(path));
    EXPECT_TRUE(throws_format_error([&] { SafetensorsFile::load(path); }, {path + ": ", c.needle}));
    // The same bytes from memory give the same rule under the given name.
    EXPECT_TRUE(
        throws_format_error([&] { SafetensorsFile::from_memory(read_all(path), "corpus-bytes"); },
                            {"corpus-bytes: ", c.needle}));
  }
}

TEST(SafetensorsCorpus, EveryFileInTheDirectoryIsListed) {
  std::set<std::string> listed;
  for (const auto& c : kCorpus) listed.insert(c.file);
  int files = 0;
  for (const auto& entry : fs::directory_iterator(corpus_dir())) {
    const std::string name = entry.path().filename().string();
    if (name == "README.md" || name == "make_corpus.py") continue;
    ++files;
    EXPECT_TRUE(listed.count(name)) << name << " is in the corpus but not in kCorpus";
  }
  EXPECT_EQ(files, static_cast<int>(std::size(kCorpus)));
}

}  // namespace
