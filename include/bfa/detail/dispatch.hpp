#pragma once
/// @file detail/dispatch.hpp
/// Run-time choice of the hot kernels' instruction set.
///
/// The SAW sums (double and float), the exact recomputation of single targets, the
/// partition rounds of the k-th largest, the selection's linear passes (ranking keys,
/// bands, winners, extremes, conversions, normalisation), the per-view row sums and the
/// heads' GELU (float) are compiled once per instruction set in src/kernels/ (the
/// portable baseline on every architecture; AVX2 + FMA and AVX-512 on x86-64; NEON on
/// AArch64) and one set is chosen once, from the CPU, at the first call: the default
/// build is as fast as one compiled with -march=native for these kernels, whatever flags
/// the library or its caller used.
///
/// The environment variable `BFA_ISA` (`baseline`, `avx2`, `avx512`, `neon`) or `set_isa`
/// forces a set (tests run every set the machine has); a set the CPU lacks, or one of
/// another architecture, is refused. Every set gives the same kept indices: the double SAW
/// is unfused (each product rounded, then added) on every set, the row sums are plain adds
/// in row order, and the float pass's error bound covers both its fused and unfused forms
/// (docs/semantics.md).
///
/// Only plain structs and function pointers cross this header: no Eigen type and no
/// inline code is shared between the per-instruction-set objects and their callers.

#include <cstdint>

namespace bfa {

/// The instruction sets the kernels are compiled for.
enum class Isa {
  baseline,  ///< portable C++ (SSE2 code on x86-64, Advanced SIMD code on AArch64)
  avx2,      ///< x86-64: AVX2 + FMA
  avx512,    ///< x86-64: AVX-512 F/DQ/BW/VL
  neon,      ///< AArch64: Advanced SIMD (every AArch64 CPU), `sdot` where it has it
};

/// "baseline", "avx2", "avx512", "neon".
const char* to_string(Isa isa) noexcept;

/// The best set this CPU runs.
Isa detected_isa() noexcept;

/// The set the kernels run now: `BFA_ISA` if set (an unknown name, or a set the CPU
/// lacks, is an InvalidArgument at the first kernel call), else `detected_isa()`.
Isa active_isa();

/// True when this CPU (and this build) runs `isa`.
bool isa_supported(Isa isa) noexcept;

/// Forces the kernels of `isa` for everything configured afterwards (SpatialWeighting
/// keeps the set it was built with). Not to be called while other threads run bfa.
/// @throws InvalidArgument when the CPU lacks `isa`.
void set_isa(Isa isa);

namespace detail {

using KIndex = std::ptrdiff_t;  // = Eigen::Index, without Eigen

/// One grid's table of kernel packets for the tiled SAW sum (spatial_weighting.hpp).
template <class T>
struct SawTable {
  const T* windows;   ///< (2H − 1)(2W − 1) packets of `lanes` values, 64-byte aligned
  KIndex rows, cols;  ///< the grid
  int tile_rows, tile_cols;
  KIndex tiles_down, tiles_across;
};

/// One instruction set's kernels.
struct Kernels {
  Isa isa;
  int lanes_double, lanes_float;  ///< lanes of one packet, the SAW tile size
  /// R of `views` (1..6) views of one grid: dst[v][n] = Σ_i src[v][i]·k_ni, raster order,
  /// each product rounded, then added (no fusion).
  void (*saw_double)(const SawTable<double>& t, int views, const double* const* src,
                     double* const* dst);
  /// The float R of `views` (1..6) views of one grid, from a table of one-row tiles: for
  /// target row rt the source rows rt − d and rt + d are added first, then each such
  /// row pair is summed over its columns on its own (fused on AVX2/AVX-512/NEON), then the
  /// pairs, d ascending. Where a tile row holds too few tiles for the views (fewer than 6
  /// accumulators), in raster order instead, each source row summed on its own, then
  /// the rows. `scratch` holds views·rows·cols floats.
  void (*saw_float)(const SawTable<float>& t, int views, const float* const* src, float* const* dst,
                    float* scratch);
  /// The double R of `count` (1..8) targets (tr[j], tc[j]) of a rows x cols grid, from the
  /// scores src[j] of their views, through the mirrored kernel rows (`mirror`,
  /// [rows, 2·cols − 1]): the bits of saw_double.
  void (*saw_exact)(const double* mirror, KIndex rows, KIndex cols, const double* const* src,
                    const KIndex* tr, const KIndex* tc, int count, double* out);
  /// Quickselect rounds of the k-th largest (detail/kth_largest.hpp): narrows (a, n, k),
  /// swapping the three buffers; true with *result when a pivot is the answer, false when
  /// the caller finishes on a[0..n) (at most `rounds` rounds, n ≤ 64, or no vector path).
  bool (*kth_rounds)(double** a, double** b, double** c, KIndex* n, KIndex* k, KIndex rounds,
                     double* result);
  /// sum[d] += rows[i·stride + d], i = 0..count, each column in ascending row order.
  void (*add_rows_float)(const float* rows, KIndex count, KIndex stride, KIndex dim, float* sum);
  void (*add_rows_double)(const double* rows, KIndex count, KIndex stride, KIndex dim, double* sum);
  /// x[i] = GELU(x[i]) = 0.5·x·(1 + erf(x/√2)) in place, erf by Eigen's float rational
  /// approximation, unfused: the same bits on every set.
  void (*gelu_float)(float* x, KIndex n);

  // The selection's linear passes (selection.hpp; `normalize` in spatial_weighting.hpp).
  // Compares, copies, conversions and one rounded operation per entry, so every set gives
  // the same values and indices as the plain loops. "Holds n": the pass may write any of
  // out[0..n), past the entries it reports.

  /// key[i] = r[i], NaN as −inf (the ranking key).
  void (*rank_keys)(const double* r, KIndex n, double* key);
  /// #{i : key[i] > t}.
  KIndex (*count_greater)(const double* key, KIndex n, double t);
  /// out[j] = key[idx[j]].
  void (*gather)(const double* key, const KIndex* idx, KIndex n, double* out);
  /// key[j] = ranking key of scale·r[idx[j]]; returns max_j |key[j]| (0 when n = 0).
  double (*scaled_keys)(const double* r, const KIndex* idx, KIndex n, double scale, double* key);
  /// The positions i with bottom ≤ key[i] ≤ top into band (ascending; band holds n);
  /// keys above top become +inf, keys below bottom (or NaN) −inf; *above = #{+inf keys}
  /// afterwards. Returns the band's size.
  KIndex (*split_band)(double* key, KIndex n, double top, double bottom, KIndex* band,
                       KIndex* above);
  /// In ascending order, base + i of every key[i] > t and of the first `equal_left` keys
  /// equal to t, into out (holds n); returns how many.
  KIndex (*take_winners)(const double* key, KIndex n, double t, KIndex equal_left, KIndex base,
                         KIndex* out);
  /// base + i of every x[i] with double(x[i]) ≥ top or ≤ bottom, ascending, into out
  /// (holds n + 1); returns how many.
  KIndex (*outside)(const float* x, KIndex n, double top, double bottom, KIndex base, KIndex* out);
  /// s[i] = double(x[i]); true when every x[i] is finite.
  bool (*widen_finite)(const float* x, KIndex n, double* s);
  /// y[i] = float(x[i]), rounded to nearest.
  void (*narrow)(const double* x, KIndex n, float* y);
  /// max_i |x[i]| (n ≥ 1, no NaN).
  double (*abs_max_float)(const float* x, KIndex n);
  /// r[i] = double(x[i]); *mn, *mx = the extremes of x (n ≥ 1, no NaN).
  void (*widen_range)(const float* x, KIndex n, double* r, double* mn, double* mx);
  /// r[i] = (r[i] − sub)/div when `subtract`, else r[i]/div.
  void (*shift_divide)(double* r, KIndex n, double sub, double div, bool subtract);
};

/// The active set (see active_isa).
const Kernels& kernels();

}  // namespace detail
}  // namespace bfa
