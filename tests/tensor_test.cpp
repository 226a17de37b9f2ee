#include "bfa/tensor.hpp"

#include <gtest/gtest.h>

#include <vector>

#include "bfa/layout.hpp"

namespace bfa {
namespace {

TEST(TokenMap, ViewsCallerMemoryWithoutCopy) {
  std::vector<float> buffer(4 * 10);
  for (std::size_t i = 0; i < buffer.size(); ++i) buffer[i] = float(i);
  TokenMap<float> view(buffer.data(), 4, 6, 10);  // 6 used columns of a 10-wide buffer
  EXPECT_EQ(view.map().data(), buffer.data());
  EXPECT_EQ(view.map().outerStride(), 10);
  EXPECT_EQ(view.map()(2, 3), 23.0f);
  EXPECT_EQ(view.row(3), buffer.data() + 30);
  buffer[31] = -1.0f;  // the view sees later writes: it holds no copy
  EXPECT_EQ(view.map()(3, 1), -1.0f);
}

TEST(TokenMap, HalfAndBfloat16ConvertToFloat) {
  std::vector<Eigen::half> h{Eigen::half(1.5f), Eigen::half(-2.0f)};
  std::vector<Eigen::bfloat16> b{Eigen::bfloat16(0.25f), Eigen::bfloat16(3.0f)};
  TokenMap<Eigen::half> hv(h.data(), 1, 2);
  TokenMap<Eigen::bfloat16> bv(b.data(), 2, 1);
  EXPECT_EQ(hv.map().template cast<float>()(0, 1), -2.0f);
  EXPECT_EQ(bv.map().template cast<float>()(0, 0), 0.25f);
  EXPECT_EQ(to_float(h[0]), 1.5f);
  EXPECT_EQ(to_float(b[1]), 3.0f);
  EXPECT_STREQ(element_name<Eigen::bfloat16>(), "bf16");
}

TEST(TokenMap, RejectsStrideBelowColumnsAndNullData) {
  std::vector<double> buffer(12);
  try {
    TokenMap<double>(buffer.data(), 3, 4, 3);
    FAIL() << "no exception";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("row_stride=3 but cols=4"), std::string::npos) << e.what();
  }
  EXPECT_THROW(TokenMap<double>(nullptr, 2, 2), InvalidArgument);
  EXPECT_NO_THROW(TokenMap<double>(nullptr, 0, 2));
  EXPECT_THROW(MutableTokenMap<double>(buffer.data(), -1, 2), std::invalid_argument);
}

TEST(ViewLayout, GlobalIndexRoundTripsThroughViewRowCol) {
  const ViewLayout layout{{2, 3}, {4, 4}, {1, 5}};
  EXPECT_EQ(layout.num_views(), 3);
  EXPECT_EQ(layout.num_tokens(), 6 + 16 + 5);
  EXPECT_EQ(layout.offset(2), 22);
  for (Index g = 0; g < layout.num_tokens(); ++g) {
    const TokenPosition p = layout.locate(g);
    EXPECT_EQ(layout.global(p.view, p.row, p.col), g);
    EXPECT_EQ(p.local, p.row * layout.grid(p.view).cols + p.col);
  }
  const TokenPosition p = layout.locate(6 + 4 * 2 + 3);
  EXPECT_EQ(p.view, 1);
  EXPECT_EQ(p.row, 2);
  EXPECT_EQ(p.col, 3);
  EXPECT_FALSE(layout.uniform_grids());
  EXPECT_TRUE(ViewLayout::uniform(3, 16, 16).uniform_grids());
}

TEST(ViewLayout, RejectsEmptyAndDegenerateGrids) {
  EXPECT_THROW(ViewLayout(std::vector<Grid>{}), InvalidArgument);
  try {
    ViewLayout{{2, 2}, {0, 3}};
    FAIL() << "no exception";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("view 1 has grid 0x3"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ViewLayout::uniform(2, 4, 4).locate(32), InvalidArgument);
}

}  // namespace
}  // namespace bfa
