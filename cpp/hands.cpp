// GPD's geometric hand evaluation, batched over samples and orientations (see hands.h).
//
// Per sample, the points within reach of its hands (a slab about the binormal plane: no hand
// box extends further along the binormal) are gathered once; each orientation then works on
// that slab in the hand frame. Comparisons use float32 thresholds (float(double expression))
// and float32 coordinates as the numpy reference does; the coordinates are taken relative to the
// sample point, so the two differ only by rounding.
#include "hands.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#ifdef _OPENMP
#include <omp.h>
#else
inline int omp_get_max_threads() { return 1; }
#endif

namespace sharedgrasp::hands {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr double kPi = 3.14159265358979323846;

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

// float32 thresholds derived once from the options (numpy casts Python floats the same way).
struct Thresholds {
  float finger_z, finger_z_clear, palm_y, palm_y_clear, palm_z_clear;
  float inner_clear, outer_clear, slide_palm, slide_tip;
  float palm_front, tip, finger_x0_clear, palm_back_clear;
  float palm_front_hit, tip_hit;  // the clearance at the front, less the touch tolerance
  float too_wide, cos_cone, extremal;
  // exact check: points farther than this from a box (per axis) cannot occupy a cell touching it
  float palm_back_reach, palm_front_reach, palm_y_reach, palm_z_reach;
  float finger_x0_reach, tip_reach, inner_reach, outer_reach, finger_z_reach;
  double slab_half;  // half thickness of a sample's slab about its binormal plane [m]
};

Thresholds thresholds(const HandSearchOptions& o) {
  const double cl = o.clearance_m, w = o.max_opening_m, t = o.finger_thickness_m;
  // A cell of side r lies within r sqrt(3) of each point it holds; 1e-5 m covers the float32
  // hand coordinates and the collision solver's tolerance.
  const double reach = o.octree_resolution_m * std::sqrt(3.0) + 1e-5;
  Thresholds th{};
  th.finger_z = static_cast<float>(o.finger_half_z_m);
  th.finger_z_clear = static_cast<float>(o.finger_half_z_m + cl);
  th.palm_y = static_cast<float>(o.palm_half_y_m);
  th.palm_y_clear = static_cast<float>(o.palm_half_y_m + cl);
  th.palm_z_clear = static_cast<float>(o.palm_half_z_m + cl);
  th.inner_clear = static_cast<float>(0.5 * w - cl);
  th.outer_clear = static_cast<float>(0.5 * w + t + cl);
  th.slide_palm = static_cast<float>(o.palm_front_x_m + cl);
  th.slide_tip = static_cast<float>(o.finger_x1_m + cl);
  th.palm_front = static_cast<float>(o.palm_front_x_m);
  th.tip = static_cast<float>(o.finger_x1_m);
  th.finger_x0_clear = static_cast<float>(o.finger_x0_m - cl);
  th.palm_front_hit = static_cast<float>(o.palm_front_x_m + cl - o.touch_tolerance_m);
  th.tip_hit = static_cast<float>(o.finger_x1_m + cl - o.touch_tolerance_m);
  th.palm_back_clear = static_cast<float>(o.palm_back_x_m - cl);
  th.too_wide = static_cast<float>(w - 2.0 * cl - 2.0 * o.extremal_m);
  th.cos_cone = static_cast<float>(std::cos(o.friction_cone_deg * (kPi / 180.0)));
  th.extremal = static_cast<float>(o.extremal_m);
  th.palm_back_reach = static_cast<float>(o.palm_back_x_m - reach);
  th.palm_front_reach = static_cast<float>(o.palm_front_x_m + reach);
  th.palm_y_reach = static_cast<float>(o.palm_half_y_m + reach);
  th.palm_z_reach = static_cast<float>(o.palm_half_z_m + reach);
  th.finger_x0_reach = static_cast<float>(o.finger_x0_m - reach);
  th.tip_reach = static_cast<float>(o.finger_x1_m + reach);
  th.inner_reach = static_cast<float>(0.5 * w - reach);
  th.outer_reach = static_cast<float>(0.5 * w + t + reach);
  th.finger_z_reach = static_cast<float>(o.finger_half_z_m + reach);
  th.slab_half = o.palm_half_z_m + std::max(cl, reach);
  return th;
}

// The points of one sample's slab relative to the sample, float32: the finger band (|z| within
// the finger pads plus clearance, first) and the palm band (the rest, only the palm reaches it).
struct Slab {
  std::vector<float> dx, dy, dz, z, nx, ny, nz, observed;
  std::vector<int> index;
  std::size_t fingers = 0;  // points [0, fingers) are the finger band
  std::size_t size() const { return dx.size(); }
};

void gather_slab(const ConstPointsMap& points, const std::uint8_t* observed,
                 const ConstPointsMap& normals, const Eigen::Vector3d& origin,
                 const Eigen::Vector3d& binormal, const Thresholds& th, Slab* slab) {
  std::vector<int> finger, palm;
  std::vector<float> zf, zp;
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const Eigen::Vector3d d = points.row(i).transpose() - origin;
    const double z = binormal.dot(d);
    if (!(std::abs(z) < th.slab_half)) continue;
    const float zf32 = static_cast<float>(z);
    if (std::abs(zf32) < th.finger_z_clear) {
      finger.push_back(static_cast<int>(i));
      zf.push_back(zf32);
    } else {
      palm.push_back(static_cast<int>(i));
      zp.push_back(zf32);
    }
  }
  slab->fingers = finger.size();
  slab->index = finger;
  slab->index.insert(slab->index.end(), palm.begin(), palm.end());
  slab->z = zf;
  slab->z.insert(slab->z.end(), zp.begin(), zp.end());
  const std::size_t m = slab->index.size();
  for (auto* v :
       {&slab->dx, &slab->dy, &slab->dz, &slab->nx, &slab->ny, &slab->nz, &slab->observed})
    v->resize(m);
  for (std::size_t j = 0; j < m; ++j) {
    const int i = slab->index[j];
    slab->dx[j] = static_cast<float>(points(i, 0) - origin[0]);
    slab->dy[j] = static_cast<float>(points(i, 1) - origin[1]);
    slab->dz[j] = static_cast<float>(points(i, 2) - origin[2]);
    slab->nx[j] = static_cast<float>(normals(i, 0));
    slab->ny[j] = static_cast<float>(normals(i, 1));
    slab->nz[j] = static_cast<float>(normals(i, 2));
    slab->observed[j] = observed[i] ? 1.0f : 0.0f;
  }
}

// Slab points along one hand's approach (x) and closing (y) axes; z is the slab's.
struct HandCoords {
  std::vector<float> x, y;
};

// Fills h with the slab in the hand's frame and returns the middle of what lies across the
// hand's path (GPD's finger placement along the closing axis).
float to_hand_frame(const Slab& s, const Eigen::Matrix3d& R, const Thresholds& th_in,
                    HandCoords* h) {
  const Thresholds th = th_in;  // a local copy: its fields stay in registers in the loops
  const std::size_t m = s.size(), f = s.fingers;
  h->x.resize(m);
  h->y.resize(m);
  const float ax = static_cast<float>(R(0, 0)), ay = static_cast<float>(R(1, 0)),
              az = static_cast<float>(R(2, 0)), cx = static_cast<float>(R(0, 1)),
              cy = static_cast<float>(R(1, 1)), cz = static_cast<float>(R(2, 1));
  const float *dx = s.dx.data(), *dy = s.dy.data(), *dz = s.dz.data();
  float *x = h->x.data(), *y = h->y.data();
  float lo = kInf, hi = -kInf;
#pragma omp simd reduction(min : lo) reduction(max : hi)
  for (std::size_t i = 0; i < f; ++i) {
    x[i] = ax * dx[i] + ay * dy[i] + az * dz[i];
    y[i] = cx * dx[i] + cy * dy[i] + cz * dz[i];
    const bool across = std::abs(y[i]) < th.palm_y;
    lo = std::min(lo, across ? y[i] : kInf);
    hi = std::max(hi, across ? y[i] : -kInf);
  }
#pragma omp simd
  for (std::size_t i = f; i < m; ++i) {
    x[i] = ax * dx[i] + ay * dy[i] + az * dz[i];
    y[i] = cx * dx[i] + cy * dy[i] + cz * dz[i];
  }
  const float y0 = 0.5f * (lo + hi);
  return std::isfinite(y0) ? y0 : 0.0f;
}

// Slide from far behind until the palm front or a finger tip touches a point (inf: nothing).
float slide(const HandCoords& h, const Slab& s, float y0, const Thresholds& th_in) {
  const Thresholds th = th_in;
  float sl = kInf;
  const float *x = h.x.data(), *y = h.y.data(), *z = s.z.data();
  const std::size_t f = s.fingers, m = s.size();
#pragma omp simd reduction(min : sl)
  for (std::size_t i = 0; i < f; ++i) {
    const float ay = std::abs(y[i] - y0);
    const bool finger = (ay > th.inner_clear) & (ay < th.outer_clear);
    const bool palm = ay < th.palm_y_clear;
    sl = std::min(sl, finger ? x[i] - th.slide_tip : (palm ? x[i] - th.slide_palm : kInf));
  }
#pragma omp simd reduction(min : sl)
  for (std::size_t i = f; i < m; ++i) {
    const bool palm = (std::abs(y[i] - y0) < th.palm_y_clear) & (std::abs(z[i]) < th.palm_z_clear);
    sl = std::min(sl, palm ? x[i] - th.slide_palm : kInf);
  }
  return sl;
}

struct Closing {
  int count = 0;
  float lo = kInf, hi = -kInf;          // shifted y extent of all closing points
  float obs_lo = kInf, obs_hi = -kInf;  // y extent of the observed ones
};

Closing closing_region(const HandCoords& h, const Slab& s, float y0, float slide_m,
                       const Thresholds& th_in) {
  const Thresholds th = th_in;
  int count = 0;
  float lo = kInf, hi = -kInf, obs_lo = kInf, obs_hi = -kInf;
  const float *x = h.x.data(), *y = h.y.data(), *z = s.z.data(), *obs = s.observed.data();
  const std::size_t f = s.fingers;
#pragma omp simd reduction(+ : count) reduction(min : lo, obs_lo) reduction(max : hi, obs_hi)
  for (std::size_t i = 0; i < f; ++i) {
    const float xr = x[i] - slide_m, ys = y[i] - y0;
    const bool in = (xr > th.palm_front) & (xr < th.tip) & (std::abs(ys) < th.inner_clear) &
                    (std::abs(z[i]) < th.finger_z);
    const bool seen = in & (obs[i] > 0.0f);
    count += in ? 1 : 0;
    lo = std::min(lo, in ? ys : kInf);
    hi = std::max(hi, in ? ys : -kInf);
    obs_lo = std::min(obs_lo, seen ? ys : kInf);
    obs_hi = std::max(obs_hi, seen ? ys : -kInf);
  }
  return {count, lo, hi, obs_lo + y0, obs_hi + y0};
}

struct Support {
  int hits = 0;  // points the open fingers or the palm hit (within the clearance)
  int left_ok = 0, right_ok = 0, total = 0;  // jaw-band points, and those inside the cone
};

// The open hand centred at yc: its hits, and GPD's Antipodal test on the observed closing
// points in the band next to each jaw (one pass; the support counts only for a clear hand).
Support clear_and_support(const HandCoords& h, const Slab& s, const Eigen::Vector3d& closing_axis,
                          float y0, float slide_m, float yc, const Closing& c,
                          const Thresholds& th_in) {
  const Thresholds th = th_in;
  const float cx = static_cast<float>(closing_axis[0]), cy = static_cast<float>(closing_axis[1]),
              cz = static_cast<float>(closing_axis[2]);
  const float left_edge = c.obs_hi - th.extremal, right_edge = c.obs_lo + th.extremal;
  int hits = 0, left_ok = 0, right_ok = 0, total = 0;
  const float *x = h.x.data(), *y = h.y.data(), *z = s.z.data(), *obs = s.observed.data();
  const float *nx = s.nx.data(), *ny = s.ny.data(), *nz = s.nz.data();
  const std::size_t f = s.fingers, m = s.size();
#pragma omp simd reduction(+ : hits, left_ok, right_ok, total)
  for (std::size_t i = 0; i < f; ++i) {
    const float xr = x[i] - slide_m, ys = y[i] - y0, az = std::abs(z[i]);
    const float yy = ys + y0, yr = std::abs(yy - yc);
    const bool finger = (xr > th.finger_x0_clear) & (xr < th.tip_hit) & (yr > th.inner_clear) &
                        (yr < th.outer_clear);
    const bool palm = (yr < th.palm_y_clear) & (xr > th.palm_back_clear) & (xr < th.palm_front_hit);
    hits += (finger | palm) ? 1 : 0;
    const bool in = (obs[i] > 0.0f) & (xr > th.palm_front) & (xr < th.tip) &
                    (std::abs(ys) < th.inner_clear) & (az < th.finger_z);
    const float n_closing = cx * nx[i] + cy * ny[i] + cz * nz[i];
    const bool left = in & (yy > left_edge), right = in & (yy < right_edge);
    total += (left ? 1 : 0) + (right ? 1 : 0);
    left_ok += (left & (n_closing > th.cos_cone)) ? 1 : 0;
    right_ok += (right & (-n_closing > th.cos_cone)) ? 1 : 0;
  }
#pragma omp simd reduction(+ : hits)
  for (std::size_t i = f; i < m; ++i) {
    const float xr = x[i] - slide_m, yr = std::abs(y[i] - yc);
    hits += ((yr < th.palm_y_clear) & (std::abs(z[i]) < th.palm_z_clear) &
             (xr > th.palm_back_clear) & (xr < th.palm_front_hit))
                ? 1
                : 0;
  }
  return {hits, left_ok, right_ok, total};
}

// The three open-hand boxes in the grasp frame: palm, left (+y) and right (-y) finger.
struct HandBoxes {
  Eigen::Vector3d center[3], half[3];
};

HandBoxes hand_boxes(const HandSearchOptions& o) {
  HandBoxes b;
  b.center[0] = {0.5 * (o.palm_back_x_m + o.palm_front_x_m), 0.0, 0.0};
  b.half[0] = {0.5 * (o.palm_front_x_m - o.palm_back_x_m), o.palm_half_y_m, o.palm_half_z_m};
  const double cx = 0.5 * (o.finger_x0_m + o.finger_x1_m);
  const double cy = 0.5 * o.max_opening_m + 0.5 * o.finger_thickness_m;
  const Eigen::Vector3d fh(0.5 * (o.finger_x1_m - o.finger_x0_m), 0.5 * o.finger_thickness_m,
                           o.finger_half_z_m);
  b.center[1] = {cx, cy, 0.0};
  b.center[2] = {cx, -cy, 0.0};
  b.half[1] = b.half[2] = fh;
  return b;
}

bool any_box_overlaps(const AlignedBox& a, const HandBoxes& b, const Eigen::Matrix3d& R,
                      const Eigen::Vector3d& p) {
  for (int k = 0; k < 3; ++k)
    if (boxes_overlap(a, p + R * b.center[k], R, b.half[k])) return true;
  return false;
}

// Exact check of the hand at (R, p) against the occupied cells of the slab's points: only
// points within a cell's reach of a box can occupy a touching cell.
bool object_cells_hit(const HandCoords& h, const Slab& s, const ConstPointsMap& points,
                      float slide_m, float yc, const HandBoxes& boxes, const Eigen::Matrix3d& R,
                      const Eigen::Vector3d& p, double cell, const Thresholds& th) {
  for (std::size_t i = 0; i < s.size(); ++i) {
    const float xr = h.x[i] - slide_m, az = std::abs(s.z[i]), yr = std::abs(h.y[i] - yc);
    const bool near_palm = xr > th.palm_back_reach && xr < th.palm_front_reach &&
                           yr < th.palm_y_reach && az < th.palm_z_reach;
    const bool near_finger = xr > th.finger_x0_reach && xr < th.tip_reach && yr > th.inner_reach &&
                             yr < th.outer_reach && az < th.finger_z_reach;
    if (!near_palm && !near_finger) continue;
    const Eigen::Vector3d q = points.row(s.index[i]).transpose();
    AlignedBox c;
    for (int a = 0; a < 3; ++a) c.lower[a] = std::floor(q[a] / cell) * cell;
    c.upper = c.lower.array() + cell;
    if (any_box_overlaps(c, boxes, R, p)) return true;
  }
  return false;
}

// One hand: line up, slide, centre, then the checks in order of precedence.
void evaluate_hand(const Slab& slab, const HandCoords& hc, float y0, const ConstPointsMap& points,
                   const Eigen::Vector3d& o, const Eigen::Matrix3d& R, const AlignedBox* table,
                   const HandBoxes& boxes, const Thresholds& th, const HandSearchOptions& options,
                   Eigen::Index hand, HandSearchResult* out) {
  const auto h = static_cast<std::size_t>(hand);
  const float sl = slide(hc, slab, y0, th);
  const Closing c = closing_region(hc, slab, y0, sl, th);
  const float yc = (c.count > 0 ? 0.5f * (c.lo + c.hi) : 0.0f) + y0;
  const float width = c.count > 0 ? c.hi - c.lo : 0.0f;
  const Eigen::Vector3d p =
      o + static_cast<double>(sl) * R.col(0) + static_cast<double>(yc) * R.col(1);
  int& reason = out->reason[h];
  out->width[h] = width;
  if (c.count < options.min_closing_points || !std::isfinite(sl) || !p.allFinite()) return;
  out->position.row(hand) = p.transpose();
  reason = static_cast<int>(HandReason::kTooWide);
  if (width > th.too_wide) return;
  reason = static_cast<int>(HandReason::kHandCollision);
  const Support sup = clear_and_support(hc, slab, R.col(1), y0, sl, yc, c, th);
  if (sup.hits > 0) return;
  out->score[h] = static_cast<double>(sup.left_ok + sup.right_ok) / std::max(sup.total, 1);
  reason = static_cast<int>(HandReason::kNotAntipodal);
  if (sup.left_ok < options.min_viable || sup.right_ok < options.min_viable) return;
  reason = static_cast<int>(HandReason::kCollisionObject);
  if (object_cells_hit(hc, slab, points, sl, yc, boxes, R, p, options.octree_resolution_m, th))
    return;
  reason = static_cast<int>(HandReason::kCollisionTable);
  if (table && any_box_overlaps(*table, boxes, R, p)) return;
  reason = static_cast<int>(HandReason::kKept);
}

// What every sample's hands share.
struct SearchContext {
  const ConstPointsMap& points;
  const std::uint8_t* observed;
  const ConstPointsMap& normals;
  const double* rotations;  // all hands' row-major 3x3 rotations
  int orientations;
  const AlignedBox* table;
  const HandBoxes& boxes;
  const Thresholds& th;
  const HandSearchOptions& options;
};

// The hands of sample s: its slab gathered once, then every orientation on it. Built for AVX2
// as well as for the baseline instruction set, the loader picking the one the CPU runs: the
// same float operations (no fused multiply-add) in wider vectors, so the same hands anywhere.
__attribute__((target_clones("avx2", "default"), flatten)) void evaluate_sample(
    const SearchContext& c, const Eigen::Vector3d& o, Eigen::Index s, Slab* slab, HandCoords* hc,
    HandSearchResult* out) {
  const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R0(c.rotations +
                                                                          9 * s * c.orientations);
  gather_slab(c.points, c.observed, c.normals, o, R0.col(2), c.th, slab);
  for (int k = 0; k < c.orientations; ++k) {
    const Eigen::Index hand = s * c.orientations + k;
    const Eigen::Matrix3d R =
        Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(c.rotations + 9 * hand);
    const float y0 = to_hand_frame(*slab, R, c.th, hc);
    evaluate_hand(*slab, *hc, y0, c.points, o, R, c.table, c.boxes, c.th, c.options, hand, out);
  }
}

}  // namespace

void HandSearchOptions::validate() const {
  const double positive[] = {palm_half_y_m, palm_half_z_m, finger_half_z_m,    finger_thickness_m,
                             max_opening_m, extremal_m,    octree_resolution_m};
  const char* names[] = {"palm_half_y_m",      "palm_half_z_m", "finger_half_z_m",
                         "finger_thickness_m", "max_opening_m", "extremal_m",
                         "octree_resolution_m"};
  for (int i = 0; i < 7; ++i)
    require(std::isfinite(positive[i]) && positive[i] > 0.0,
            std::string(names[i]) + " must be finite and > 0, got " + std::to_string(positive[i]));
  require(std::isfinite(touch_tolerance_m) && touch_tolerance_m >= 0.0,
          "touch_tolerance_m must be finite and >= 0, got " + std::to_string(touch_tolerance_m));
  require(std::isfinite(clearance_m) && clearance_m >= 0.0,
          "clearance_m must be finite and >= 0, got " + std::to_string(clearance_m));
  require(std::isfinite(palm_back_x_m) && std::isfinite(palm_front_x_m) &&
              palm_back_x_m < palm_front_x_m,
          "palm_back_x_m must be finite and below palm_front_x_m");
  require(std::isfinite(finger_x0_m) && std::isfinite(finger_x1_m) && finger_x0_m < finger_x1_m,
          "finger_x0_m must be finite and below finger_x1_m");
  require(palm_front_x_m < finger_x1_m, "palm_front_x_m must be below finger_x1_m (the tips)");
  require(friction_cone_deg > 0.0 && friction_cone_deg < 90.0,
          "friction_cone_deg must be in (0, 90), got " + std::to_string(friction_cone_deg));
  require(min_viable >= 1, "min_viable must be >= 1, got " + std::to_string(min_viable));
  require(threads >= 0, "threads must be >= 0 (0: all cores), got " + std::to_string(threads));
  require(min_closing_points >= 1,
          "min_closing_points must be >= 1, got " + std::to_string(min_closing_points));
}

bool boxes_overlap(const AlignedBox& a, const Eigen::Vector3d& c, const Eigen::Matrix3d& R,
                   const Eigen::Vector3d& h) {
  // Gottschalk et al., "OBBTree", SIGGRAPH 1996: 15 candidate separating axes.
  const Eigen::Vector3d ha = 0.5 * (a.upper - a.lower);
  const Eigen::Vector3d t = c - 0.5 * (a.upper + a.lower);  // in a's (world) axes
  const Eigen::Matrix3d absR = R.cwiseAbs().array() + 1e-12;
  for (int i = 0; i < 3; ++i)  // a's axes
    if (std::abs(t[i]) > ha[i] + absR.row(i).dot(h)) return false;
  for (int j = 0; j < 3; ++j)  // the oriented box's axes
    if (std::abs(R.col(j).dot(t)) > absR.col(j).dot(ha) + h[j]) return false;
  for (int i = 0; i < 3; ++i) {  // cross products e_i x R_j
    const int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
    for (int j = 0; j < 3; ++j) {
      const int j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      const double ra = ha[i1] * absR(i2, j) + ha[i2] * absR(i1, j);
      const double rb = h[j1] * absR(i, j2) + h[j2] * absR(i, j1);
      if (std::abs(t[i2] * R(i1, j) - t[i1] * R(i2, j)) > ra + rb) return false;
    }
  }
  return true;
}

namespace {

// The occupied cells of a cloud (integer cell indices), grouped by blocks of kBlock^3 cells so
// that a box visits only the blocks its bounding box meets.
constexpr int kBlock = 8;

struct CellGrid {
  double cell_m = 0.0;
  Eigen::Vector3i key_lo = Eigen::Vector3i::Zero();  // the smallest cell index on each axis
  Eigen::Vector3i blocks = Eigen::Vector3i::Zero();  // blocks along each axis
  std::vector<int> start;                            // CSR offsets into keys, per block
  std::vector<Eigen::Vector3i> keys;                 // occupied cells, block by block

  int block_of(const Eigen::Vector3i& key) const {
    const Eigen::Vector3i b = (key - key_lo) / kBlock;
    return (b[0] * blocks[1] + b[1]) * blocks[2] + b[2];
  }
};

// floor(x) as an int, clamped far outside any cloud's cells (no overflow for a distant box).
int cell_index(double x) { return static_cast<int>(std::clamp(std::floor(x), -1e9, 1e9)); }

// Cells as coal's makeOctree fills them: each coordinate cast to float, then octomap's
// floor(coordinate * (1 / resolution)).
CellGrid occupied_cells(const ConstPointsMap& points, double cell_m) {
  CellGrid g;
  g.cell_m = cell_m;
  const double factor = 1.0 / cell_m;
  std::vector<std::array<int, 3>> keys(static_cast<std::size_t>(points.rows()));
  for (Eigen::Index i = 0; i < points.rows(); ++i)
    for (int a = 0; a < 3; ++a)
      keys[i][a] = cell_index(factor * static_cast<double>(static_cast<float>(points(i, a))));
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  if (keys.empty()) return g;
  Eigen::Vector3i lo = Eigen::Vector3i::Constant(std::numeric_limits<int>::max());
  Eigen::Vector3i hi = Eigen::Vector3i::Constant(std::numeric_limits<int>::min());
  for (const auto& k : keys)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], k[a]);
      hi[a] = std::max(hi[a], k[a]);
    }
  g.key_lo = lo;
  g.blocks = (hi - lo) / kBlock + Eigen::Vector3i::Ones();
  const int n_blocks = g.blocks.prod();
  g.start.assign(static_cast<std::size_t>(n_blocks) + 1, 0);
  for (const auto& k : keys) ++g.start[g.block_of({k[0], k[1], k[2]}) + 1];
  for (int b = 0; b < n_blocks; ++b) g.start[b + 1] += g.start[b];
  g.keys.resize(keys.size());
  std::vector<int> fill(g.start.begin(), g.start.end() - 1);
  for (const auto& k : keys) g.keys[fill[g.block_of({k[0], k[1], k[2]})]++] = {k[0], k[1], k[2]};
  return g;
}

// A cell (axis-aligned) against an oriented box (centre c, axes the columns of R, half
// extents h) on the 15 separating axes, each gap and overlap measured in metres along its unit
// axis: clear if some axis separates them by more than margin_m, a hit if every axis overlaps
// by more than margin_m (the penetration depth of two boxes is attained on one of these axes),
// else undecided. Edge pairs that are parallel give no axis.
CellVerdict classify_cell(const AlignedBox& a, const Eigen::Vector3d& c, const Eigen::Matrix3d& R,
                          const Eigen::Matrix3d& absR, const Eigen::Vector3d& h, double margin_m) {
  const Eigen::Vector3d ha = 0.5 * (a.upper - a.lower);
  const Eigen::Vector3d t = c - 0.5 * (a.upper + a.lower);
  double depth = std::numeric_limits<double>::infinity();
  // false when the axis separates them by more than the margin
  auto overlaps = [&](double distance, double radius, double length) {
    if (length < 1e-9) return true;
    const double overlap = (radius - distance) / length;
    depth = std::min(depth, overlap);
    return overlap >= -margin_m;
  };
  for (int i = 0; i < 3; ++i)
    if (!overlaps(std::abs(t[i]), ha[i] + absR.row(i).dot(h), 1.0)) return CellVerdict::kClear;
  for (int j = 0; j < 3; ++j)
    if (!overlaps(std::abs(R.col(j).dot(t)), absR.col(j).dot(ha) + h[j], 1.0))
      return CellVerdict::kClear;
  for (int i = 0; i < 3; ++i) {
    const int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
    for (int j = 0; j < 3; ++j) {
      const int j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      const double ra = ha[i1] * absR(i2, j) + ha[i2] * absR(i1, j);
      const double rb = h[j1] * absR(i, j2) + h[j2] * absR(i, j1);
      const double length = std::hypot(R(i1, j), R(i2, j));
      if (!overlaps(std::abs(t[i2] * R(i1, j) - t[i1] * R(i2, j)), ra + rb, length))
        return CellVerdict::kClear;
    }
  }
  return depth > margin_m ? CellVerdict::kHit : CellVerdict::kUndecided;
}

// One box at (c, R) against the grid: the worst verdict over the cells its bounding box meets.
CellVerdict box_verdict(const CellGrid& g, const Eigen::Vector3d& c, const Eigen::Matrix3d& R,
                        const Eigen::Vector3d& h, double margin_m) {
  const Eigen::Matrix3d absR = R.cwiseAbs();
  const Eigen::Vector3d reach = absR * h + Eigen::Vector3d::Constant(margin_m);
  Eigen::Vector3i k_lo, k_hi, b_lo, b_hi;
  for (int a = 0; a < 3; ++a) {  // cells [k r, (k + 1) r] that can meet [c - reach, c + reach]
    k_lo[a] = cell_index((c[a] - reach[a]) / g.cell_m) - 1;
    k_hi[a] = cell_index((c[a] + reach[a]) / g.cell_m) + 1;
    b_lo[a] = std::max(0, (std::max(k_lo[a], g.key_lo[a]) - g.key_lo[a]) / kBlock);
    b_hi[a] = std::min(g.blocks[a] - 1, (k_hi[a] - g.key_lo[a]) / kBlock);
    if (k_hi[a] < g.key_lo[a] || b_lo[a] > b_hi[a]) return CellVerdict::kClear;
  }
  CellVerdict worst = CellVerdict::kClear;
  for (int bx = b_lo[0]; bx <= b_hi[0]; ++bx)
    for (int by = b_lo[1]; by <= b_hi[1]; ++by)
      for (int bz = b_lo[2]; bz <= b_hi[2]; ++bz) {
        const int b = (bx * g.blocks[1] + by) * g.blocks[2] + bz;
        for (int i = g.start[b]; i < g.start[b + 1]; ++i) {
          const Eigen::Vector3i& k = g.keys[i];
          if ((k.array() < k_lo.array()).any() || (k.array() > k_hi.array()).any()) continue;
          const AlignedBox cell{k.cast<double>() * g.cell_m,
                                (k + Eigen::Vector3i::Ones()).cast<double>() * g.cell_m};
          const CellVerdict v = classify_cell(cell, c, R, absR, h, margin_m);
          if (v == CellVerdict::kHit) return v;
          if (v == CellVerdict::kUndecided) worst = v;
        }
      }
  return worst;
}

}  // namespace

std::vector<CellVerdict> hand_cell_verdicts(const ConstPointsMap& points, const double* poses,
                                            Eigen::Index n_poses,
                                            const std::vector<GraspFrameBox>& boxes, double cell_m,
                                            double margin_m, int threads) {
  require(std::isfinite(cell_m) && cell_m > 0.0, "cell_m must be finite and > 0");
  require(std::isfinite(margin_m) && margin_m >= 0.0, "margin_m must be finite and >= 0");
  require(threads >= 0, "threads must be >= 0 (0: all cores)");
  std::vector<CellVerdict> out(static_cast<std::size_t>(n_poses), CellVerdict::kClear);
  const CellGrid grid = occupied_cells(points, cell_m);
  if (grid.keys.empty()) return out;
#pragma omp parallel for schedule(dynamic, 16) \
    num_threads(threads > 0 ? threads : omp_get_max_threads())
  for (Eigen::Index k = 0; k < n_poses; ++k) {
    const Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> T(poses + 16 * k);
    const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
    const Eigen::Vector3d p = T.topRightCorner<3, 1>();
    CellVerdict worst = CellVerdict::kClear;
    for (const GraspFrameBox& b : boxes) {
      const CellVerdict v = box_verdict(grid, p + R * b.center, R, b.half, margin_m);
      if (v == CellVerdict::kHit) {
        worst = v;
        break;
      }
      if (v == CellVerdict::kUndecided) worst = v;
    }
    out[static_cast<std::size_t>(k)] = worst;
  }
  return out;
}

HandSearchResult search_hands(const ConstPointsMap& points, const std::uint8_t* observed,
                              const ConstPointsMap& normals, const ConstPointsMap& origins,
                              const double* rotations, int orientations, const AlignedBox* table,
                              const HandSearchOptions& options) {
  const Thresholds th = thresholds(options);
  const HandBoxes boxes = hand_boxes(options);
  const Eigen::Index S = origins.rows(), H = S * orientations;
  HandSearchResult out;
  out.position = PointsRM::Zero(H, 3);
  out.width.assign(static_cast<std::size_t>(H), 0.0);
  out.score.assign(static_cast<std::size_t>(H), 0.0);
  out.reason.assign(static_cast<std::size_t>(H), static_cast<int>(HandReason::kEmptyClosingRegion));
  const SearchContext context{points, observed, normals, rotations, orientations,
                              table,  boxes,    th,      options};
#pragma omp parallel num_threads(options.threads > 0 ? options.threads : omp_get_max_threads())
  {
    Slab slab;
    HandCoords hc;
#pragma omp for schedule(dynamic, 4)
    for (Eigen::Index s = 0; s < S; ++s)
      evaluate_sample(context, origins.row(s).transpose(), s, &slab, &hc, &out);
  }
  return out;
}

}  // namespace sharedgrasp::hands
