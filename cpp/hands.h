// GPD's geometric hand evaluation (ten Pas et al., IJRR 2017, section 4): for every sample and
// hand orientation, slide the open hand along its approach until it touches the cloud, centre
// it on what lies between the jaws, and test the closing region, the hand boxes and the
// antipodal support of each jaw. Batched over all samples and orientations of one cloud.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "pointcloud.h"

namespace sharedgrasp::hands {

// Why a hand was rejected, in order of precedence (the most basic failure is reported).
enum class HandReason : int {
  kKept = -1,
  kEmptyClosingRegion = 0,  // too few points between the fingers after sliding
  kTooWide = 1,             // the object spans the whole opening
  kHandCollision = 2,       // fingers or palm hit a point once centred on the object
  kNotAntipodal = 3,        // a jaw lacks observed support inside the friction cone
  kCollisionObject = 4,     // exact check: an open-hand box meets an occupied cell of the cloud
  kCollisionTable = 5,      // exact check: an open-hand box meets the table box
};
inline constexpr int kNumReasons = 6;
inline constexpr const char* kReasonNames[kNumReasons] = {
    "empty_closing_region", "too_wide",         "hand_collision",
    "not_antipodal",        "collision_object", "collision_table"};

// The hand in the grasp frame (x approach, y closing, z binormal) and the search thresholds.
struct HandSearchOptions {
  double palm_back_x_m = 0.0;   // back face of the palm box along the approach
  double palm_front_x_m = 0.0;  // front face of the palm (back of the closing region)
  double palm_half_y_m = 0.0;
  double palm_half_z_m = 0.0;
  double finger_x0_m = 0.0;  // finger pads span [finger_x0_m, finger_x1_m] (x1 = tips)
  double finger_x1_m = 0.0;
  double finger_half_z_m = 0.0;
  double finger_thickness_m = 0.0;
  double max_opening_m = 0.0;  // gap between the pads' inner faces, fully open
  double clearance_m = 0.004;  // free space kept between hand boxes and points
  // The hand is slid until a point lies exactly at the clearance in front of the palm or the
  // tips; points within this of that clearance count as touching, not hitting.
  double touch_tolerance_m = 1e-6;
  double extremal_m = 0.003;  // band next to each jaw where contacts are looked for
  double friction_cone_deg = 20.0;
  int min_viable = 6;           // viable contacts per jaw
  int min_closing_points = 10;  // points the closing region must hold
  // Cell size of the occupancy grid of the exact collision check [m]: the cloud occupies the
  // cubes [i r, (i + 1) r) holding a point (the leaves of an octree built from it, e.g. coal's
  // makeOctree). Hands that pass the search are tested box against cell exactly (separating
  // axes); a table box, when given, likewise.
  double octree_resolution_m = 0.003;
  int threads = 0;  // OpenMP threads over the samples; 0: all cores

  // Throws std::invalid_argument naming the first bad field and what is valid.
  void validate() const;
};

struct HandSearchResult {
  PointsRM position;          // (H, 3) grasp frame origin of each hand [m]
  std::vector<double> width;  // (H,) extent of the closing points across the jaws [m]
  std::vector<double> score;  // (H,) antipodal fraction (0 unless the hand is clear)
  std::vector<int> reason;    // (H,) HandReason values
};

// An axis-aligned box in the cloud frame (the support table).
struct AlignedBox {
  Eigen::Vector3d lower, upper;
};

// Hands for S samples x O orientations, H = S * O, hand h = s * O + o; table may be null.
// points, normals: (N, 3); observed: (N,) nonzero for observed points (the others, e.g. a
// modelled unseen volume, are obstacles and closing-region points but never contact evidence;
// their normals are not read). origins: (S, 3) sample points. rotations: H row-major 3x3
// matrices whose columns are the hand axes (approach, closing, binormal) in the cloud frame,
// all orientations of a sample sharing its binormal.
// Coordinates and thresholds are float32 like the numpy reference
// (sharedgrasp.grasping.candidates.search_hands), taken relative to the sample point, so both
// agree up to rounding at threshold crossings. Hands are independent: any thread count gives
// the same result.
HandSearchResult search_hands(const ConstPointsMap& points, const std::uint8_t* observed,
                              const ConstPointsMap& normals, const ConstPointsMap& origins,
                              const double* rotations, int orientations, const AlignedBox* table,
                              const HandSearchOptions& options);

// An open-hand box in the grasp frame: axis-aligned there, centre and half extents [m].
struct GraspFrameBox {
  Eigen::Vector3d center, half;
};

// What the cell check knows of one hand against an occupied-cell cloud.
enum class CellVerdict : std::int8_t {
  kUndecided = -1,  // some box lies within the margin of a cell's surface, none sure to overlap
  kClear = 0,       // every box is farther than the margin from every occupied cell
  kHit = 1,         // some box overlaps an occupied cell by more than the margin
};

// The verdict of the open hand (its boxes) at each of K poses T_base_grasp (row-major 4x4,
// 16 K doubles) against the cells of side cell_m that hold a point of the cloud: the leaves of
// the octree coal builds from it (coal.makeOctree: coordinates cast to float, cell index
// floor(coordinate * (1 / cell_m))). A box and a cell are compared on the 15 separating axes;
// within margin_m of touching the answer is left undecided, for an exact solver to settle
// (coal's GJK works to 1e-6 m). Poses are independent: any thread count gives the same result.
std::vector<CellVerdict> hand_cell_verdicts(const ConstPointsMap& points, const double* poses,
                                            Eigen::Index n_poses,
                                            const std::vector<GraspFrameBox>& boxes, double cell_m,
                                            double margin_m, int threads);

// Separating-axis test of an axis-aligned box against an oriented box (centre c, rotation R
// whose columns are its axes, half extents h); touching counts as overlapping.
bool boxes_overlap(const AlignedBox& a, const Eigen::Vector3d& c, const Eigen::Matrix3d& R,
                   const Eigen::Vector3d& h);

}  // namespace sharedgrasp::hands
