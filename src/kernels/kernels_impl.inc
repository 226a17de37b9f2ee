// The hot kernels, compiled once per instruction set: src/kernels/kernels_<isa>.cpp define
// BFA_KERNEL_ISA (the namespace, named after the set), BFA_KERNEL_BYTES (bytes of one
// vector), BFA_KERNEL_REGS (vector registers) and BFA_KERNEL_ENUM, include this file and
// are compiled with that set's flags and -ffp-contract=off.
//
// The baseline set (kernels_baseline.cpp) is the portable code: GCC vector extensions of
// 16 bytes and builtins, no intrinsics, so it compiles for any architecture (the compiler
// maps the vectors to SSE2 on x86-64, to Advanced SIMD on AArch64, to scalar code where
// there is no vector unit). The other sets add intrinsics in the branches below:
// AVX2/AVX-512 (BFA_KERNEL_AVX512, __AVX2__) and NEON (BFA_KERNEL_NEON, kernels_neon.cpp:
// the fused float pass, and the passes that pack indices).
//
// Isolation (the one-definition trap): an inline function or template instantiated here
// and also elsewhere would share its mangled name, and the linker keeps one copy, so
// baseline code could end up running AVX-512 instructions. This file therefore uses no
// Eigen and no standard-library templates or inline functions: GCC vector extensions,
// the intrinsics headers (always inlined, never emitted) and builtins only, everything in
// an anonymous namespace inside an ISA-named one. tests/CMakeLists.txt checks each object
// for weak (shared) definitions.
#include "bfa/detail/dispatch.hpp"
#include "kernel_isa.hpp"  // BFA_KERNEL_AVX512 and the intrinsics (native or emulated)

namespace bfa::kernels::BFA_KERNEL_ISA {
namespace {

using detail::KIndex;
using detail::SawTable;

constexpr int kBytes = BFA_KERNEL_BYTES;
constexpr int kRegs = BFA_KERNEL_REGS;

typedef double VD __attribute__((vector_size(kBytes)));
typedef float VF __attribute__((vector_size(kBytes)));

template <class T>
struct Vec;
template <>
struct Vec<double> {
  using type = VD;
  static constexpr int lanes = kBytes / 8;
};
template <>
struct Vec<float> {
  using type = VF;
  static constexpr int lanes = kBytes / 4;
};

constexpr KIndex lo(KIndex a, KIndex b) {
  return a < b ? a : b;
}
constexpr int clamp_int(int x, int a, int b) {
  return x < a ? a : x > b ? b : x;
}

// Broadcasts (a lane-by-lane fill would compile to one masked load per lane).
#if BFA_KERNEL_BYTES == 64
inline VD splat(double x) { return (VD)_mm512_set1_pd(x); }
inline VF splat(float x) { return (VF)_mm512_set1_ps(x); }
#elif BFA_KERNEL_BYTES == 32
inline VD splat(double x) { return (VD)_mm256_set1_pd(x); }
inline VF splat(float x) { return (VF)_mm256_set1_ps(x); }
#else
static_assert(BFA_KERNEL_BYTES == 16, "the portable sets have 16-byte vectors");
inline VD splat(double x) { return VD{x, x}; }
inline VF splat(float x) { return VF{x, x, x, x}; }
#endif

// acc + b·k: unfused in double on every set (the contract's sum); fused in float where
// the set has FMA (the float pass's bound covers both).
inline VD madd(VD b, VD k, VD acc) {
  return acc + b * k;
}
inline VF madd(VF b, VF k, VF acc) {
#if BFA_KERNEL_AVX512
  return (VF)_mm512_fmadd_ps((__m512)b, (__m512)k, (__m512)acc);
#elif defined(__FMA__)
  return (VF)_mm256_fmadd_ps((__m256)b, (__m256)k, (__m256)acc);
#elif BFA_KERNEL_NEON
  return (VF)vfmaq_f32((float32x4_t)acc, (float32x4_t)b, (float32x4_t)k);
#else
  return acc + b * k;
#endif
}

// Keeps the loaded packet in a register for all views: left alone, GCC folds the load
// into every multiply-add that uses it, more loads than the ports sustain (3 views of
// 27x27 in double: 48 us against 37 us). Emits nothing. A scheduling hint only: emulated
// (kernel_isa.hpp) a 64-byte packet fits no register, and the hint is left out; so it is
// on architectures other than x86-64 and AArch64 (whose vector registers are "v" and "w").
template <class V>
inline void keep_in_register([[maybe_unused]] V& k) {
#if !BFA_KERNEL_EMULATED && (defined(__x86_64__) || defined(__i386__))
  __asm__("" : "+v"(k));
#elif defined(__aarch64__)
  __asm__("" : "+w"(k));
#endif
}

// One kernel packet of the window table: an aligned load (the table's packets are
// 64-byte aligned, detail::SawTable). Emulated, the 64-byte load is made of two 32-byte
// ones that would not fault on a packet aligned to 32 bytes only, so the alignment the
// AVX-512 load needs is checked here instead (the emulated tests' only addition).
template <class V, class T>
inline V load_packet(const T* p) {
#if BFA_KERNEL_EMULATED
  if (reinterpret_cast<__UINTPTR_TYPE__>(p) % sizeof(V) != 0) __builtin_abort();
#endif
  return *reinterpret_cast<const V*>(p);
}

template <class T>
inline void store_tile(const SawTable<T>& t, const typename Vec<T>::type& acc, KIndex rt, KIndex ct,
                       T* r) {
  const KIndex rows = lo(t.tile_rows, t.rows - rt);
  const KIndex cols = lo(t.tile_cols, t.cols - ct);
  for (KIndex a = 0; a < rows; ++a)
    for (KIndex b = 0; b < cols; ++b) r[(rt + a) * t.cols + ct + b] = acc[a * t.tile_cols + b];
}

// Tiles [first, first + NT) (raster order of tiles) of VS views. Source i = (rs, cs), in
// ascending raster order, meets tile j through the window at offset (rt_j − rs, ct_j − cs):
// the same pointer step for every tile. In double each lane is one running sum over all
// sources; in float (the float pass where a tile row is too short for the paired kernel
// below) each source row is summed into a fresh register and added to a total at the
// row's end.
template <class T, int VS, int NT>
void weigh_run(const SawTable<T>& t, const T* const* src, T* const* dst, KIndex first) {
  using V = typename Vec<T>::type;
  constexpr int lanes = Vec<T>::lanes;
  constexpr bool kRowSums = sizeof(T) == 4;
  const KIndex h = t.rows, w = t.cols, span = 2 * w - 1;
  const T* base[NT];
  KIndex rt[NT], ct[NT];
  for (int j = 0; j < NT; ++j) {
    rt[j] = (first + j) / t.tiles_across * t.tile_rows;
    ct[j] = (first + j) % t.tiles_across * t.tile_cols;
    base[j] = t.windows + ((rt[j] + h - 1) * span + ct[j] + w - 1) * lanes;
  }
  V acc[NT][VS], total[NT][VS];
  for (int j = 0; j < NT; ++j)
    for (int v = 0; v < VS; ++v) acc[j][v] = total[j][v] = splat(T(0));
  for (KIndex rs = 0; rs < h; ++rs) {
    const KIndex row = rs * span * lanes;
    for (KIndex cs = 0; cs < w; ++cs) {
      const KIndex step = row + cs * lanes, i = rs * w + cs;
      // Unrolled whatever the optimisation level: the sums must live in registers.
      V b[VS];
#pragma GCC unroll 8
      for (int v = 0; v < VS; ++v) b[v] = splat(src[v][i]);
#pragma GCC unroll 8
      for (int j = 0; j < NT; ++j) {
        V k = load_packet<V>(base[j] - step);
        keep_in_register(k);
#pragma GCC unroll 8
        for (int v = 0; v < VS; ++v) acc[j][v] = madd(b[v], k, acc[j][v]);
      }
    }
    if constexpr (kRowSums) {
#pragma GCC unroll 8
      for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
        for (int v = 0; v < VS; ++v) {
          total[j][v] = total[j][v] + acc[j][v];
          acc[j][v] = splat(T(0));
        }
    }
  }
  for (int j = 0; j < NT; ++j)
    for (int v = 0; v < VS; ++v)
      store_tile<T>(t, kRowSums ? total[j][v] : acc[j][v], rt[j], ct[j], dst[v]);
}

// Tiles [first, end) in runs of NT, the rest in runs of NT/2, ...
template <class T, int VS, int NT>
void weigh_tiles(const SawTable<T>& t, const T* const* src, T* const* dst, KIndex first) {
  const KIndex end = t.tiles_down * t.tiles_across;
  for (; first + NT <= end; first += NT) weigh_run<T, VS, NT>(t, src, dst, first);
  if constexpr (NT > 1) weigh_tiles<T, VS, NT / 2>(t, src, dst, first);
}

// All tiles of VS views, NT tiles (each for all VS views) at a time: accumulators in three
// quarters of the registers, at most 8 tiles (more spread the loads over more of the
// window table than L1 keeps: one 27x27 view 1.7x slower with 16 tiles than with 8).
template <class T, int VS>
void weigh_views(const SawTable<T>& t, const T* const* src, T* const* dst) {
  constexpr int nt = clamp_int(kRegs * 3 / 4 / VS, 1, 8);
  weigh_tiles<T, VS, nt>(t, src, dst, 0);
}

// Views of one grid, at most kGroup at a time: with 16 registers, 4 or more views leave
// too few for the accumulators, the broadcast scores and the kernel packet (6 views of
// 27x27 in float spilled: 3.0x the time of 3 views). Each view's sums are the same
// whatever the grouping.
constexpr int kGroup = kRegs >= 32 ? 6 : 3;

template <class T>
void saw(const SawTable<T>& t, int views, const T* const* src, T* const* dst) {
  for (; views > kGroup; views -= kGroup, src += kGroup, dst += kGroup)
    weigh_views<T, kGroup>(t, src, dst);
  switch (views) {
    case 1:
      return weigh_views<T, 1>(t, src, dst);
    case 2:
      return weigh_views<T, 2>(t, src, dst);
    case 3:
      return weigh_views<T, 3>(t, src, dst);
    case 4:
      return weigh_views<T, 4>(t, src, dst);
    case 5:
      return weigh_views<T, 5>(t, src, dst);
    default:
      return weigh_views<T, 6>(t, src, dst);
  }
}

void saw_double(const SawTable<double>& t, int views, const double* const* src,
                double* const* dst) {
  saw<double>(t, views, src, dst);
}

// ---- The float pass: paired source rows ----
// The float table has one-row tiles (tile_rows = 1), so a source in row rt − d and one in
// row rt + d meet every target of tile row rt through the same packet (the kernel
// depends on |dr| only). Their scores are added first, P_d[c] = S[rt − d][c] +
// S[rt + d][c] (the one row that exists where the other does not), and each row P_d,
// d = 0..D with D = max(rt, H − 1 − rt), is summed over its W columns into a fresh
// register, then added to the tile's total: Σ_rt (D + 1) of the H² row sums (560 of 729 at
// 27x27), each step one multiply-add. The bound (SpatialWeighting::float_error_bound)
// counts the roundings of this order.

// pair[(d − 1)·W + c] = S[rt − d][c] + S[rt + d][c] for d = 1..m, from the scores s
// (H x W); m = min(rt, H − 1 − rt), the rows with a partner on both sides.
void make_pairs(const float* s, KIndex w, KIndex rt, KIndex m, float* pair) {
  constexpr KIndex P = Vec<float>::lanes;
  for (KIndex d = 1; d <= m; ++d) {
    float* out = pair + (d - 1) * w;
    const float* up = s + (rt - d) * w;
    const float* dn = s + (rt + d) * w;
    KIndex c = 0;
    for (; c + P <= w; c += P) {
      VF x, y;
      __builtin_memcpy(&x, up + c, sizeof x);
      __builtin_memcpy(&y, dn + c, sizeof y);
      x = x + y;
      __builtin_memcpy(out + c, &x, sizeof x);
    }
    for (; c < w; ++c) out[c] = up[c] + dn[c];
  }
}

// Tiles [first, first + NT) of target row rt (one-row tiles, `lanes` columns each) of VS
// views. Row d of the sum is S[rt] for d = 0, the pair sum pair[v] row d − 1 for
// 1 ≤ d ≤ m, and the one source row that exists for m < d < rows: rt − d when `above`,
// else rt + d.
template <int VS, int NT>
void weigh_paired_run(const SawTable<float>& t, const float* const* src, const float* const* pair,
                      float* const* dst, KIndex rt, KIndex m, KIndex rows, bool above,
                      KIndex first) {
  using V = VF;
  constexpr int lanes = Vec<float>::lanes;
  const KIndex h = t.rows, w = t.cols, span = 2 * w - 1;
  const float* base[NT];
  KIndex ct[NT];
  for (int j = 0; j < NT; ++j) {
    ct[j] = (first + j) * lanes;
    base[j] = t.windows + ((h - 1) * span + ct[j] + w - 1) * lanes;  // offset (0, ct − 0)
  }
  V acc[NT][VS], total[NT][VS];
  for (int j = 0; j < NT; ++j)
    for (int v = 0; v < VS; ++v) acc[j][v] = total[j][v] = splat(0.0f);
  for (KIndex d = 0; d < rows; ++d) {
    const KIndex row = d * span * lanes;
    const float* p[VS];
    for (int v = 0; v < VS; ++v)
      p[v] = d == 0   ? src[v] + rt * w
             : d <= m ? pair[v] + (d - 1) * w
                      : src[v] + (above ? rt - d : rt + d) * w;
    for (KIndex cs = 0; cs < w; ++cs) {
      const KIndex step = row - cs * lanes;  // offset (d, ct − cs)
      V b[VS];
#pragma GCC unroll 8
      for (int v = 0; v < VS; ++v) b[v] = splat(p[v][cs]);
#pragma GCC unroll 8
      for (int j = 0; j < NT; ++j) {
        V k = load_packet<V>(base[j] + step);
        keep_in_register(k);
#pragma GCC unroll 8
        for (int v = 0; v < VS; ++v) acc[j][v] = madd(b[v], k, acc[j][v]);
      }
    }
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
      for (int v = 0; v < VS; ++v) {
        total[j][v] = total[j][v] + acc[j][v];
        acc[j][v] = splat(0.0f);
      }
  }
  for (int j = 0; j < NT; ++j)
    for (int v = 0; v < VS; ++v) {
      if (ct[j] + lanes <= w)  // the whole tile lies in the row: one store
        __builtin_memcpy(dst[v] + rt * w + ct[j], &total[j][v], sizeof(V));
      else
        store_tile<float>(t, total[j][v], rt, ct[j], dst[v]);
    }
}

template <int VS, int NT>
void weigh_paired_tiles(const SawTable<float>& t, const float* const* src,
                        const float* const* pair, float* const* dst, KIndex rt, KIndex m,
                        KIndex rows, bool above, KIndex first) {
  for (; first + NT <= t.tiles_across; first += NT)
    weigh_paired_run<VS, NT>(t, src, pair, dst, rt, m, rows, above, first);
  if constexpr (NT > 1)
    weigh_paired_tiles<VS, NT / 2>(t, src, pair, dst, rt, m, rows, above, first);
}

// Every target row of VS views; scratch holds VS·H·W floats (the pair sums).
template <int VS>
void weigh_paired(const SawTable<float>& t, const float* const* src, float* const* dst,
                  float* scratch) {
  constexpr int nt = clamp_int(kRegs * 3 / 4 / VS, 1, 8);
  const KIndex h = t.rows, w = t.cols;
  float* pair[VS];
  for (int v = 0; v < VS; ++v) pair[v] = scratch + v * h * w;
  for (KIndex rt = 0; rt < h; ++rt) {
    const bool above = rt > h - 1 - rt;  // the rows without a partner lie above rt
    const KIndex m = above ? h - 1 - rt : rt, rows = (above ? rt : h - 1 - rt) + 1;
    for (int v = 0; v < VS; ++v) make_pairs(src[v], w, rt, m, pair[v]);
    weigh_paired_tiles<VS, nt>(t, src, pair, dst, rt, m, rows, above, 0);
  }
}

// The paired kernel sums one tile row at a time: where that row holds fewer than
// kMinChains accumulators (tiles across x views), their multiply-add chains leave the
// units idle (16x16 on AVX-512: one tile a row, 3 chains for 3 views), and the
// raster-order kernel over several tile rows (with row sums) is faster.
constexpr KIndex kMinChains = 6;

void saw_float(const SawTable<float>& t, int views, const float* const* src, float* const* dst,
               float* scratch) {
  if (t.tiles_across * (views < kGroup ? views : kGroup) < kMinChains)
    return saw<float>(t, views, src, dst);
  for (; views > kGroup; views -= kGroup, src += kGroup, dst += kGroup)
    weigh_paired<kGroup>(t, src, dst, scratch);
  switch (views) {
    case 1:
      return weigh_paired<1>(t, src, dst, scratch);
    case 2:
      return weigh_paired<2>(t, src, dst, scratch);
    case 3:
      return weigh_paired<3>(t, src, dst, scratch);
    case 4:
      return weigh_paired<4>(t, src, dst, scratch);
    case 5:
      return weigh_paired<5>(t, src, dst, scratch);
    default:
      return weigh_paired<6>(t, src, dst, scratch);
  }
}

// NB targets side by side (independent chains hide the latency; unused chains repeat the
// first target), each summed as saw_double sums its lane: source (rs, cs) meets target
// (rt, ct) through entry cs − ct + W − 1 of mirrored row |rt − rs|.
template <int NB>
void exact_block(const double* mirror, KIndex rows, KIndex cols, const double* const* src,
                 const KIndex* tr, const KIndex* tc, int count, double* out) {
  const KIndex span = 2 * cols - 1;
  const double* s[NB];
  KIndex r[NB], c[NB];
  double acc[NB];
  for (int j = 0; j < NB; ++j) {
    const int q = j < count ? j : 0;
    s[j] = src[q];
    r[j] = tr[q];
    c[j] = tc[q];
    acc[j] = 0.0;
  }
  for (KIndex rs = 0; rs < rows; ++rs) {
    const double* row[NB];
    for (int j = 0; j < NB; ++j) {
      const KIndex d = r[j] > rs ? r[j] - rs : rs - r[j];
      row[j] = mirror + d * span + (cols - 1) - c[j];
    }
    const KIndex first = rs * cols;
    for (KIndex cs = 0; cs < cols; ++cs)
      for (int j = 0; j < NB; ++j) acc[j] = acc[j] + s[j][first + cs] * row[j][cs];
  }
  for (int j = 0; j < count; ++j) out[j] = acc[j];
}

void saw_exact(const double* mirror, KIndex rows, KIndex cols, const double* const* src,
               const KIndex* tr, const KIndex* tc, int count, double* out) {
  if (count > 4)
    exact_block<8>(mirror, rows, cols, src, tr, tc, count, out);
  else if (count > 2)
    exact_block<4>(mirror, rows, cols, src, tr, tc, count, out);
  else if (count == 2)
    exact_block<2>(mirror, rows, cols, src, tr, tc, count, out);
  else
    exact_block<1>(mirror, rows, cols, src, tr, tc, count, out);
}

typedef long long VL __attribute__((vector_size(kBytes)));
typedef float VFH __attribute__((vector_size(kBytes / 2)));  // as many floats as VD lanes
constexpr KIndex kLanesD = Vec<double>::lanes;

inline VD load_d(const double* p) {
  VD v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
inline void store_d(double* p, VD v) {
  __builtin_memcpy(p, &v, sizeof v);
}
inline VD load_widened(const float* p) {
  VFH h;
  __builtin_memcpy(&h, p, sizeof h);
  return __builtin_convertvector(h, VD);
}
inline double lane_min(VD v) {
  double m = v[0];
  for (int j = 1; j < kLanesD; ++j) m = v[j] < m ? v[j] : m;
  return m;
}
inline double lane_max(VD v) {
  double m = v[0];
  for (int j = 1; j < kLanesD; ++j) m = v[j] > m ? v[j] : m;
  return m;
}
inline KIndex lane_sum(VL v) {
  long long s = 0;
  for (int j = 0; j < kLanesD; ++j) s += v[j];
  return KIndex(s);
}

#if defined(__AVX2__)
// For each 4-bit mask, the 32-bit lane permutation that moves the masked 64-bit lanes
// to the front, in order (_mm256_permutevar8x32_epi32).
struct PackTable {
  int lanes[16][8];
};
constexpr PackTable make_pack_table() {
  PackTable t{};
  for (int m = 0; m < 16; ++m) {
    int c = 0;
    for (int j = 0; j < 4; ++j)
      if ((m >> j) & 1) {
        t.lanes[m][2 * c] = 2 * j;
        t.lanes[m][2 * c + 1] = 2 * j + 1;
        ++c;
      }
    for (; c < 4; ++c) t.lanes[m][2 * c] = 0, t.lanes[m][2 * c + 1] = 1;
  }
  return t;
}
alignas(32) constexpr PackTable kPack = make_pack_table();

// Stores the masked lanes of v (in order) at p, all four lanes written; returns how many.
inline KIndex pack_store(KIndex* p, __m256i v, int mask) {
  const __m256i perm = _mm256_load_si256(reinterpret_cast<const __m256i*>(kPack.lanes[mask]));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), _mm256_permutevar8x32_epi32(v, perm));
  return KIndex(__builtin_popcount(unsigned(mask)));
}
inline __m256d pack_d(__m256d v, int mask) {
  const __m256i perm = _mm256_load_si256(reinterpret_cast<const __m256i*>(kPack.lanes[mask]));
  return _mm256_castsi256_pd(_mm256_permutevar8x32_epi32(_mm256_castpd_si256(v), perm));
}
#elif BFA_KERNEL_NEON
// Two 64-bit lanes packed by their mask (all-ones lanes are taken): lane 1 moves down
// where lane 0 is not taken, and both lanes are stored; returns how many are taken.
inline KIndex pack_store(KIndex* p, int64x2_t v, uint64x2_t m) {
  const uint64x2_t first = vdupq_laneq_u64(m, 0);
  vst1q_s64(reinterpret_cast<std::int64_t*>(p), vbslq_s64(first, v, vextq_s64(v, v, 1)));
  return KIndex(vaddvq_u64(vshrq_n_u64(m, 63)));
}
inline KIndex pack_store_d(double* p, float64x2_t v, uint64x2_t m) {
  const uint64x2_t first = vdupq_laneq_u64(m, 0);
  vst1q_f64(p, vbslq_f64(first, v, vextq_f64(v, v, 1)));
  return KIndex(vaddvq_u64(vshrq_n_u64(m, 63)));
}
#endif

// Quickselect rounds with a three-way partition: the keys greater than the pivot and
// those less than it compressed 8 at a time (AVX-512) or packed 4 (AVX2) or 2 (NEON) at a
// time into the two other buffers, the equal ones only counted. About 0.3 ns per key and
// round, against ~3 ns for std::nth_element, which the caller runs on what is left.
bool kth_rounds([[maybe_unused]] double** pa, [[maybe_unused]] double** pb,
                [[maybe_unused]] double** pc, [[maybe_unused]] KIndex* pn,
                [[maybe_unused]] KIndex* pk, [[maybe_unused]] KIndex rounds,
                [[maybe_unused]] double* result) {
#if BFA_KERNEL_AVX512
  double *a = *pa, *b = *pb, *c = *pc;
  KIndex n = *pn, k = *pk;
  bool found = false;
  while (n > 64 && rounds-- > 0) {
    // Median of three spread samples.
    double x = a[n / 4], y = a[n / 2], z = a[n - 1 - n / 4], tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    if (y > z) tmp = y, y = z, z = tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    const double pivot = y;
    const __m512d p = _mm512_set1_pd(pivot);
    KIndex ng = 0, nl = 0, i = 0;
    for (; i + 8 <= n; i += 8) {
      const __m512d v = _mm512_loadu_pd(a + i);
      const __mmask8 gt = _mm512_cmp_pd_mask(v, p, _CMP_GT_OQ);
      const __mmask8 lt = _mm512_cmp_pd_mask(v, p, _CMP_LT_OQ);
      // Compress in a register and store all 8 lanes: the overhang is overwritten by the
      // next store or lies in the slack (a compressing store to memory is slow on some
      // cores).
      _mm512_storeu_pd(b + ng, _mm512_maskz_compress_pd(gt, v));
      _mm512_storeu_pd(c + nl, _mm512_maskz_compress_pd(lt, v));
      ng += KIndex(__builtin_popcount(unsigned(gt)));
      nl += KIndex(__builtin_popcount(unsigned(lt)));
    }
    for (; i < n; ++i) {
      const double v = a[i];
      b[ng] = v;
      ng += KIndex(v > pivot);
      c[nl] = v;
      nl += KIndex(v < pivot);
    }
    double* t;
    if (k <= ng) {  // in the greater part: continue there, the other two are scratch
      t = a, a = b, b = t;
      n = ng;
    } else if (k <= n - nl) {  // among the keys equal to the pivot
      *result = pivot;
      found = true;
      break;
    } else {
      k -= n - nl;
      t = a, a = c, c = t;
      n = nl;
    }
  }
  *pa = a, *pb = b, *pc = c, *pn = n, *pk = k;
  return found;
#elif defined(__AVX2__)
  // The same rounds, four keys a step, packed by a lane permutation.
  double *a = *pa, *b = *pb, *c = *pc;
  KIndex n = *pn, k = *pk;
  bool found = false;
  while (n > 64 && rounds-- > 0) {
    double x = a[n / 4], y = a[n / 2], z = a[n - 1 - n / 4], tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    if (y > z) tmp = y, y = z, z = tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    const double pivot = y;
    const __m256d p = _mm256_set1_pd(pivot);
    KIndex ng = 0, nl = 0, i = 0;
    for (; i + 4 <= n; i += 4) {
      const __m256d v = _mm256_loadu_pd(a + i);
      const int gt = _mm256_movemask_pd(_mm256_cmp_pd(v, p, _CMP_GT_OQ));
      const int lt = _mm256_movemask_pd(_mm256_cmp_pd(v, p, _CMP_LT_OQ));
      _mm256_storeu_pd(b + ng, pack_d(v, gt));
      _mm256_storeu_pd(c + nl, pack_d(v, lt));
      ng += KIndex(__builtin_popcount(unsigned(gt)));
      nl += KIndex(__builtin_popcount(unsigned(lt)));
    }
    for (; i < n; ++i) {
      const double v = a[i];
      b[ng] = v;
      ng += KIndex(v > pivot);
      c[nl] = v;
      nl += KIndex(v < pivot);
    }
    double* t;
    if (k <= ng) {
      t = a, a = b, b = t;
      n = ng;
    } else if (k <= n - nl) {
      *result = pivot;
      found = true;
      break;
    } else {
      k -= n - nl;
      t = a, a = c, c = t;
      n = nl;
    }
  }
  *pa = a, *pb = b, *pc = c, *pn = n, *pk = k;
  return found;
#elif BFA_KERNEL_NEON
  // The same rounds, two keys a vector and two vectors a step, packed by pack_store_d.
  double *a = *pa, *b = *pb, *c = *pc;
  KIndex n = *pn, k = *pk;
  bool found = false;
  while (n > 64 && rounds-- > 0) {
    double x = a[n / 4], y = a[n / 2], z = a[n - 1 - n / 4], tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    if (y > z) tmp = y, y = z, z = tmp;
    if (x > y) tmp = x, x = y, y = tmp;
    const double pivot = y;
    const float64x2_t p = vdupq_n_f64(pivot);
    KIndex ng = 0, nl = 0, i = 0;
    for (; i + 4 <= n; i += 4) {
      const float64x2_t v0 = vld1q_f64(a + i), v1 = vld1q_f64(a + i + 2);
      ng += pack_store_d(b + ng, v0, vcgtq_f64(v0, p));
      nl += pack_store_d(c + nl, v0, vcltq_f64(v0, p));
      ng += pack_store_d(b + ng, v1, vcgtq_f64(v1, p));
      nl += pack_store_d(c + nl, v1, vcltq_f64(v1, p));
    }
    for (; i < n; ++i) {
      const double v = a[i];
      b[ng] = v;
      ng += KIndex(v > pivot);
      c[nl] = v;
      nl += KIndex(v < pivot);
    }
    double* t;
    if (k <= ng) {
      t = a, a = b, b = t;
      n = ng;
    } else if (k <= n - nl) {
      *result = pivot;
      found = true;
      break;
    } else {
      k -= n - nl;
      t = a, a = c, c = t;
      n = nl;
    }
  }
  *pa = a, *pb = b, *pc = c, *pn = n, *pk = k;
  return found;
#else
  return false;
#endif
}

// Column sums blocked so that 8 vectors of partial sums stay in registers across 16 rows;
// through `sum` between blocks, so the bits are those of `for (i) sum += row i`.
template <class T>
void add_rows(const T* rows, KIndex count, KIndex stride, KIndex dim, T* sum) {
  using V = typename Vec<T>::type;
  constexpr KIndex P = Vec<T>::lanes;
  constexpr KIndex kRows = 16;
  for (KIndex i0 = 0; i0 < count; i0 += kRows) {
    const KIndex i1 = lo(count, i0 + kRows);
    KIndex d = 0;
    for (; d + 8 * P <= dim; d += 8 * P) {
      V a[8];
      __builtin_memcpy(a, sum + d, sizeof a);
      for (KIndex i = i0; i < i1; ++i) {
        V r[8];
        __builtin_memcpy(r, rows + i * stride + d, sizeof r);
        for (int q = 0; q < 8; ++q) a[q] = a[q] + r[q];
      }
      __builtin_memcpy(sum + d, a, sizeof a);
    }
    for (; d + P <= dim; d += P) {
      V a;
      __builtin_memcpy(&a, sum + d, sizeof a);
      for (KIndex i = i0; i < i1; ++i) {
        V r;
        __builtin_memcpy(&r, rows + i * stride + d, sizeof r);
        a = a + r;
      }
      __builtin_memcpy(sum + d, &a, sizeof a);
    }
    for (; d < dim; ++d) {
      T a = sum[d];
      for (KIndex i = i0; i < i1; ++i) a += rows[i * stride + d];
      sum[d] = a;
    }
  }
}

void add_rows_float(const float* rows, KIndex count, KIndex stride, KIndex dim, float* sum) {
  add_rows<float>(rows, count, stride, dim, sum);
}
void add_rows_double(const double* rows, KIndex count, KIndex stride, KIndex dim, double* sum) {
  add_rows<double>(rows, count, stride, dim, sum);
}

// GELU, x·Φ(x) = 0.5·x·(1 + erf(x/√2)), in float: erf by the odd/even rational
// approximation Eigen uses for float (clamped to [−4, 4], coefficients below), every step
// unfused, so every set gives the bits of the baseline set (and of Eigen's own SSE2 code).
template <class V, class F>
inline V gelu(V x, F splat_f) {
  const V xc = x * splat_f(0.70710678118654752440f);
  const V hi = splat_f(4.0f), lo4 = splat_f(-4.0f);
  V t = xc < hi ? xc : hi;
  t = t > lo4 ? t : lo4;
  const V x2 = t * t;
  V p = x2 * splat_f(-2.72614225801306e-10f) + splat_f(2.77068142495902e-08f);
  p = x2 * p + splat_f(-2.10102402082508e-06f);
  p = x2 * p + splat_f(-5.69250639462346e-05f);
  p = x2 * p + splat_f(-7.34990630326855e-04f);
  p = x2 * p + splat_f(-2.95459980854025e-03f);
  p = x2 * p + splat_f(-1.60960333262415e-02f);
  p = t * p;
  V q = x2 * splat_f(-1.45660718464996e-05f) + splat_f(-2.13374055278905e-04f);
  q = x2 * q + splat_f(-1.68282697438203e-03f);
  q = x2 * q + splat_f(-7.37332916720468e-03f);
  q = x2 * q + splat_f(-1.42647390514189e-02f);
  return (splat_f(0.5f) * x) * (splat_f(1.0f) + p / q);
}

void gelu_float(float* x, KIndex n) {
  constexpr KIndex P = Vec<float>::lanes;
  KIndex i = 0;
  for (; i + P <= n; i += P) {
    VF v;
    __builtin_memcpy(&v, x + i, sizeof v);
    v = gelu(v, [](float c) { return splat(c); });
    __builtin_memcpy(x + i, &v, sizeof v);
  }
  for (; i < n; ++i) x[i] = gelu(x[i], [](float c) { return c; });
}

// ---- The selection's linear passes (selection.hpp, spatial_weighting.hpp's normalize) ----
// Compares, copies, conversions and one rounded operation per entry, in the order the
// scalar code takes them: every set gives the same values and the same indices. The
// passes that write the indices of the entries a test picks pack them with a lane
// permutation on AVX2 and AVX-512 (the AVX2 form on both: four 64-bit lanes a step), two
// lanes a step on NEON (pack_store), and branch-free scalar code on the baseline set.

// key[i] = r[i], NaN ranking as −inf.
void rank_keys(const double* r, KIndex n, double* key) {
  const VD ninf = splat(-__builtin_inf());
  KIndex i = 0;
  for (; i + kLanesD <= n; i += kLanesD) {
    const VD x = load_d(r + i);
    store_d(key + i, x == x ? x : ninf);
  }
  for (; i < n; ++i) key[i] = r[i] == r[i] ? r[i] : -__builtin_inf();
}

KIndex count_greater(const double* key, KIndex n, double t) {
  const VD tv = splat(t);
  VL acc = {};
  KIndex i = 0;
  for (; i + kLanesD <= n; i += kLanesD) acc -= (VL)(load_d(key + i) > tv);
  KIndex c = lane_sum(acc);
  for (; i < n; ++i) c += KIndex(key[i] > t);
  return c;
}

// out[j] = key[idx[j]].
void gather(const double* key, const KIndex* idx, KIndex n, double* out) {
  KIndex j = 0;
#if defined(__AVX2__)
  for (; j + 4 <= n; j += 4) {
    const __m256i ix = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx + j));
    _mm256_storeu_pd(out + j, _mm256_i64gather_pd(key, ix, 8));
  }
#endif
  for (; j < n; ++j) out[j] = key[idx[j]];
}

// key[j] = rank key of scale·r[idx[j]]; returns max_j |key[j]| (0 for n = 0).
double scaled_keys(const double* r, const KIndex* idx, KIndex n, double scale, double* key) {
  double m = 0.0;
  for (KIndex j = 0; j < n; ++j) {
    const double f = scale * r[idx[j]];
    const double x = f == f ? f : -__builtin_inf();
    key[j] = x;
    const double a = x < 0.0 ? -x : x;
    m = a > m ? a : m;
  }
  return m;
}

// The band of top_refining: positions with bottom ≤ key ≤ top go to band (ascending),
// keys above it become +inf and keys below −inf; *above = how many keys are +inf after.
// Returns the band's size. band holds n entries.
KIndex split_band(double* key, KIndex n, double top, double bottom, KIndex* band, KIndex* above) {
  const double inf = __builtin_inf();
  KIndex nb = 0, i = 0, up = 0;
#if defined(__AVX2__)
  const __m256d tv = _mm256_set1_pd(top), bv = _mm256_set1_pd(bottom);
  const __m256d pinf = _mm256_set1_pd(inf), ninf = _mm256_set1_pd(-inf);
  __m256i ix = _mm256_set_epi64x(3, 2, 1, 0);
  const __m256i four = _mm256_set1_epi64x(4);
  for (; i + 4 <= n; i += 4) {
    const __m256d x = _mm256_loadu_pd(key + i);
    const __m256d gt = _mm256_cmp_pd(x, tv, _CMP_GT_OQ);
    const __m256d in = _mm256_and_pd(_mm256_cmp_pd(x, tv, _CMP_LE_OQ),
                                     _mm256_cmp_pd(x, bv, _CMP_GE_OQ));
    const __m256d y = _mm256_blendv_pd(_mm256_blendv_pd(ninf, x, in), pinf, gt);
    _mm256_storeu_pd(key + i, y);
    up += KIndex(__builtin_popcount(unsigned(_mm256_movemask_pd(_mm256_cmp_pd(y, pinf, _CMP_EQ_OQ)))));
    nb += pack_store(band + nb, ix, _mm256_movemask_pd(in));
    ix = _mm256_add_epi64(ix, four);
  }
#elif BFA_KERNEL_NEON
  const float64x2_t tv = vdupq_n_f64(top), bv = vdupq_n_f64(bottom);
  const float64x2_t pinf = vdupq_n_f64(inf), ninf = vdupq_n_f64(-inf);
  int64x2_t ix = {0, 1};
  const int64x2_t two = vdupq_n_s64(2);
  for (; i + 2 <= n; i += 2, ix = vaddq_s64(ix, two)) {
    const float64x2_t x = vld1q_f64(key + i);
    const uint64x2_t gt = vcgtq_f64(x, tv);
    const uint64x2_t in = vandq_u64(vcleq_f64(x, tv), vcgeq_f64(x, bv));
    const float64x2_t y = vbslq_f64(gt, pinf, vbslq_f64(in, x, ninf));
    vst1q_f64(key + i, y);
    up += KIndex(vaddvq_u64(vshrq_n_u64(vceqq_f64(y, pinf), 63)));
    nb += pack_store(band + nb, ix, in);
  }
#endif
  for (; i < n; ++i) {
    const double x = key[i];
    const bool in = x <= top && x >= bottom;
    band[nb] = i;
    nb += KIndex(in);
    const double y = x > top ? inf : in ? x : -inf;
    key[i] = y;
    up += KIndex(y == inf);
  }
  *above = up;
  return nb;
}

// In ascending order: out[c++] = base + i for every key[i] > t and for the first
// `equal_left` keys equal to t; returns c. out holds n entries.
KIndex take_winners(const double* key, KIndex n, double t, KIndex equal_left, KIndex base,
                    KIndex* out) {
  KIndex c = 0, i = 0;
#if defined(__AVX2__)
  const __m256d tv = _mm256_set1_pd(t);
  __m256i ix = _mm256_add_epi64(_mm256_set_epi64x(3, 2, 1, 0), _mm256_set1_epi64x(base));
  const __m256i four = _mm256_set1_epi64x(4);
  for (; i + 4 <= n; i += 4, ix = _mm256_add_epi64(ix, four)) {
    const __m256d x = _mm256_loadu_pd(key + i);
    const int gt = _mm256_movemask_pd(_mm256_cmp_pd(x, tv, _CMP_GT_OQ));
    const int eq = _mm256_movemask_pd(_mm256_cmp_pd(x, tv, _CMP_EQ_OQ));
    if (eq != 0 && equal_left > 0) {
      for (KIndex q = i; q < i + 4; ++q) {
        out[c] = base + q;
        const bool win = key[q] > t || (key[q] == t && equal_left > 0);
        equal_left -= KIndex(key[q] == t && win);
        c += KIndex(win);
      }
      continue;
    }
    c += pack_store(out + c, ix, gt);
  }
#elif BFA_KERNEL_NEON
  const float64x2_t tv = vdupq_n_f64(t);
  int64x2_t ix = vaddq_s64(int64x2_t{0, 1}, vdupq_n_s64(base));
  const int64x2_t two = vdupq_n_s64(2);
  for (; i + 2 <= n; i += 2, ix = vaddq_s64(ix, two)) {
    const float64x2_t x = vld1q_f64(key + i);
    if (equal_left > 0 && vmaxvq_u32(vreinterpretq_u32_u64(vceqq_f64(x, tv))) != 0) {
      for (KIndex q = i; q < i + 2; ++q) {
        out[c] = base + q;
        const bool win = key[q] > t || (key[q] == t && equal_left > 0);
        equal_left -= KIndex(key[q] == t && win);
        c += KIndex(win);
      }
      continue;
    }
    c += pack_store(out + c, ix, vcgtq_f64(x, tv));
  }
#endif
  for (; i < n; ++i) {
    out[c] = base + i;
    const double x = key[i];
    if (x > t) {
      ++c;
    } else if (x == t && equal_left > 0) {
      --equal_left;
      ++c;
    }
  }
  return c;
}

// out[c++] = base + i for every x[i] with double(x[i]) ≥ top or ≤ bottom; returns c.
// out holds n + 1 entries.
KIndex outside(const float* x, KIndex n, double top, double bottom, KIndex base, KIndex* out) {
  KIndex c = 0, i = 0;
#if defined(__AVX2__)
  const __m256d tv = _mm256_set1_pd(top), bv = _mm256_set1_pd(bottom);
  __m256i ix = _mm256_add_epi64(_mm256_set_epi64x(3, 2, 1, 0), _mm256_set1_epi64x(base));
  const __m256i four = _mm256_set1_epi64x(4);
  for (; i + 4 <= n; i += 4, ix = _mm256_add_epi64(ix, four)) {
    const __m256d v = _mm256_cvtps_pd(_mm_loadu_ps(x + i));
    const __m256d m = _mm256_or_pd(_mm256_cmp_pd(v, tv, _CMP_GE_OQ), _mm256_cmp_pd(v, bv, _CMP_LE_OQ));
    c += pack_store(out + c, ix, _mm256_movemask_pd(m));
  }
#elif BFA_KERNEL_NEON
  const float64x2_t tv = vdupq_n_f64(top), bv = vdupq_n_f64(bottom);
  int64x2_t ix = vaddq_s64(int64x2_t{0, 1}, vdupq_n_s64(base));
  const int64x2_t two = vdupq_n_s64(2);
  for (; i + 2 <= n; i += 2, ix = vaddq_s64(ix, two)) {
    const float64x2_t v = vcvt_f64_f32(vld1_f32(x + i));
    c += pack_store(out + c, ix, vorrq_u64(vcgeq_f64(v, tv), vcleq_f64(v, bv)));
  }
#endif
  for (; i < n; ++i) {
    out[c] = base + i;
    c += KIndex((double(x[i]) >= top) | (double(x[i]) <= bottom));
  }
  return c;
}

// s[i] = double(x[i]); true when every x[i] is finite.
bool widen_finite(const float* x, KIndex n, double* s) {
  const VD zero = splat(0.0);
  VL bad = {};
  KIndex i = 0;
  for (; i + kLanesD <= n; i += kLanesD) {
    const VD v = load_widened(x + i);
    store_d(s + i, v);
    bad |= (VL)(v - v != zero);  // NaN for inf and NaN
  }
  bool ok = true;
  for (int j = 0; j < kLanesD; ++j) ok = ok && bad[j] == 0;
  for (; i < n; ++i) {
    const double v = double(x[i]);
    s[i] = v;
    ok = ok && v - v == 0.0;
  }
  return ok;
}

// y[i] = float(x[i]), rounded to nearest.
void narrow(const double* x, KIndex n, float* y) {
  KIndex i = 0;
  for (; i + kLanesD <= n; i += kLanesD) {
    const VFH h = __builtin_convertvector(load_d(x + i), VFH);
    __builtin_memcpy(y + i, &h, sizeof h);
  }
  for (; i < n; ++i) y[i] = float(x[i]);
}

// max |x[i]| (n ≥ 1, none NaN), widened.
double abs_max_float(const float* x, KIndex n) {
  const VD zero = splat(0.0);
  VD m = zero;
  KIndex i = 0;
  for (; i + kLanesD <= n; i += kLanesD) {
    VD v = load_widened(x + i);
    v = v < zero ? -v : v;
    m = v > m ? v : m;
  }
  double r = lane_max(m);
  for (; i < n; ++i) {
    const double v = double(x[i]) < 0.0 ? -double(x[i]) : double(x[i]);
    r = v > r ? v : r;
  }
  return r;
}

// r[i] = double(x[i]) and the extremes of x (n ≥ 1, none NaN), widened.
void widen_range(const float* x, KIndex n, double* r, double* mn, double* mx) {
  double a = double(x[0]), b = a;
  KIndex i = 0;
  if (n >= kLanesD) {
    VD lo_v = load_widened(x), hi_v = lo_v;
    for (; i + kLanesD <= n; i += kLanesD) {
      const VD v = load_widened(x + i);
      store_d(r + i, v);
      lo_v = v < lo_v ? v : lo_v;
      hi_v = v > hi_v ? v : hi_v;
    }
    a = lane_min(lo_v);
    b = lane_max(hi_v);
  }
  for (; i < n; ++i) {
    const double v = double(x[i]);
    r[i] = v;
    a = v < a ? v : a;
    b = v > b ? v : b;
  }
  *mn = a;
  *mx = b;
}

// r[i] = (r[i] − sub)/div when `subtract`, else r[i]/div: one rounding each.
void shift_divide(double* r, KIndex n, double sub, double div, bool subtract) {
  const VD sv = splat(sub), dv = splat(div);
  KIndex i = 0;
  if (subtract) {
    for (; i + kLanesD <= n; i += kLanesD) store_d(r + i, (load_d(r + i) - sv) / dv);
    for (; i < n; ++i) r[i] = (r[i] - sub) / div;
  } else {
    for (; i + kLanesD <= n; i += kLanesD) store_d(r + i, load_d(r + i) / dv);
    for (; i < n; ++i) r[i] = r[i] / div;
  }
}

}  // namespace

extern const detail::Kernels table;
const detail::Kernels table = {
    BFA_KERNEL_ENUM, Vec<double>::lanes, Vec<float>::lanes, &saw_double,      &saw_float,
    &saw_exact,      &kth_rounds,        &add_rows_float,   &add_rows_double, &gelu_float,
    // the selection's linear passes
    &rank_keys, &count_greater, &gather, &scaled_keys, &split_band, &take_winners, &outside,
    &widen_finite, &narrow, &abs_max_float, &widen_range, &shift_divide,
};

}  // namespace bfa::kernels::BFA_KERNEL_ISA
