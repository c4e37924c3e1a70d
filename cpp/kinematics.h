// Serial revolute chain of the 7-DOF arm: forward kinematics, geometric Jacobian, Yoshikawa
// manipulability (eq. 8), joint-limit penalty (eq. 9), penalized manipulability C = P M (eq. 10),
// batched damped-least-squares inverse kinematics, and the penalized-manipulability search over
// grasp candidates.
//
// Pure C++17 + Eigen. The chain is built from parameters handed over at run time (read from the
// Pinocchio model of the robot description); no robot number lives in this file. An ArmChain is
// immutable after construction: every method is const and may run in several threads at once.
// Randomness (IK restarts, self-motion samples) comes from a seeded stream per target, so a
// result depends only on the inputs, the seed and the target's index in its batch.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <limits>
#include <string>

namespace sharedgrasp::kinematics {

constexpr int kDof = 7;

using Config = Eigen::Matrix<double, kDof, 1>;    // joint angles [rad]
using Jacobian = Eigen::Matrix<double, 6, kDof>;  // [linear; angular] in the base frame
using Pose = Eigen::Matrix<double, 4, 4>;         // homogeneous T_base_frame
using RowPose = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using RowJacobian = Eigen::Matrix<double, 6, kDof, Eigen::RowMajor>;

// Row-major batches, laid out as numpy's C-ordered (N, 7), (N, 4, 4) and (N, 6, 7) arrays.
using ConfigBatch = Eigen::Matrix<double, Eigen::Dynamic, kDof, Eigen::RowMajor>;
using PoseBatch = Eigen::Matrix<double, Eigen::Dynamic, 16, Eigen::RowMajor>;
using JacobianBatch = Eigen::Matrix<double, Eigen::Dynamic, 6 * kDof, Eigen::RowMajor>;
using ScalarBatch = Eigen::VectorXd;

// The chain as read from the robot model. Joint i is placed in joint i-1's frame (the first in
// the base frame) by joint_placements[i] and turns about axes[i] (in its own frame); the
// end-effector frame sits at T_last_ee in the last joint's frame.
struct ChainParameters {
  std::array<Pose, kDof> joint_placements;
  std::array<Eigen::Vector3d, kDof> axes;
  Pose T_last_ee = Pose::Identity();
  Config lower = Config::Zero();  // [rad]
  Config upper = Config::Zero();  // [rad]
};

// Damped-least-squares IK settings. Defaults: 1 mm / 0.5 degree.
struct IkOptions {
  double tol_pos_m = 1e-3;
  double tol_rot_rad = 0.5 * 3.14159265358979323846 / 180.0;
  int max_iters = 1000;  // total iteration budget per target, over all restarts
  int restarts = 40;     // random restarts allowed per target after a stall
  std::uint64_t seed = 0;
  // Damping lambda^2 = damping_bias + damping_error * |e|^2 / 2 (Sugihara, IEEE T-RO 2011)
  //                  + damping_singular * (1 - M / singular_manipulability)^2 below that M
  //                    (Nakamura and Hanafusa, ASME J. Dyn. Sys. Meas. Control 1986).
  double damping_bias = 1e-4;
  double damping_error = 0.03;
  double damping_singular = 1e-2;
  double singular_manipulability = 1e-2;
  double max_step_rad = 1.0;  // largest joint change per iteration
  int stall_iters = 3;        // iterations without 1 % progress before a restart
  // OpenMP threads over the targets of a batch (ik_batch, search); 0: all cores. Each target is
  // solved alone from its own random stream, so any count gives the same result.
  int threads = 1;
};

struct IkSolution {
  Config q = Config::Zero();
  bool success = false;
  double pos_err_m = 0.0;
  double rot_err_rad = 0.0;
  int iterations = 0;
  int restarts = 0;
};

struct IkBatchResult {
  ConfigBatch q;
  Eigen::Matrix<bool, Eigen::Dynamic, 1> success;
  Eigen::VectorXd pos_err_m;
  Eigen::VectorXd rot_err_rad;
  Eigen::VectorXi iterations;
  Eigen::VectorXi restarts;
  std::string repr() const;
};

// Penalized-manipulability search (eq. 8-10) over grasp candidates.
struct SearchOptions {
  IkOptions ik;
  // Scaling of eq. (9); no default here (the reasoning for one lives with DEFAULT_PENALTY_K in
  // sharedgrasp/kinematics/chain.py): search() rejects a k that is not finite and > 0.
  double k = std::numeric_limits<double>::quiet_NaN();
  bool use_penalty = true;  // rank by C = P M (eq. 10) or by M alone (eq. 8)
  // Extra IK solves per reachable candidate from random seeds, then steps climbing the
  // self-motion from the best of them. Against a brute force (the best C of 1000 IK solutions
  // from random seeds) on 40 random reachable poses and 4 seeds, the C kept with 32 samples is
  // at least 0.90 of the brute-force best (5th percentile 0.965, median 0.999); with 8 samples
  // the 5th percentile is 0.87: the self-motion has separate branches and a few samples can
  // miss the best one.
  int self_motion_samples = 32;
  int refine_steps = 10;
};

struct SearchResult {
  ConfigBatch q;
  Eigen::Matrix<bool, Eigen::Dynamic, 1> reachable;
  Eigen::VectorXd manipulability;  // M (eq. 8)
  Eigen::VectorXd penalty;         // P (eq. 9)
  Eigen::VectorXd penalized;       // C = P M (eq. 10)
  Eigen::VectorXd score;           // the ranking value: C with the penalty, else M
  Eigen::VectorXi order;           // reachable candidates, best first
  int best_index = -1;             // -1 when no candidate is reachable
  std::string repr() const;
};

class ArmChain {
 public:
  // Throws std::invalid_argument when a placement is not a rigid transform, an axis is zero,
  // a value is not finite or a lower limit is not below its upper limit.
  explicit ArmChain(const ChainParameters& params);

  const Config& lower() const { return lower_; }
  const Config& upper() const { return upper_; }

  // Upper bound on the distance from joint 1's origin (fixed in the base frame) to the
  // end-effector: the sum of the link offsets after it [m].
  double reach_m() const { return reach_m_; }
  // The same bound for the last joint's origin, which the target pose fixes (whatever the last
  // angle): T_base_target * T_last_ee^-1. It also rejects poses whose orientation puts the
  // wrist out of reach.
  double wrist_reach_m() const { return wrist_reach_m_; }
  const Eigen::Vector3d& p_base_joint1() const { return joints_[0].p_parent_joint; }
  // Both bounds hold (a necessary condition for reaching T_base_target).
  bool within_reach(const Pose& T_base_target) const;

  // T_base_ee at q; fills the geometric Jacobian too when J is not null.
  void forward(const Config& q, Pose* T_base_ee, Jacobian* J) const;

  // Yoshikawa manipulability sqrt(det(J J^T)) (eq. 8), from a modified Gram-Schmidt
  // orthogonalisation of J's rows (accurate to about 1e-13 relative even near singularities).
  static double manipulability(const Jacobian& J);

  // Joint-limit penalty P (eq. 9) with scaling k; each factor is clamped at 0, so P = 0 at and
  // beyond a limit.
  double penalty(const Config& q, double k) const;

  // Damped-least-squares IK from q_seed (clamped into the limits). On failure the returned q is
  // the configuration with the smallest error found, always inside the limits. `stream` selects
  // the random stream of the restarts.
  IkSolution solve_ik(const Pose& T_target, const Config& q_seed, const IkOptions& options,
                      std::uint64_t stream) const;

  // Batches. Outputs must be sized by the caller (same number of rows as Q).
  void fk_batch(const Eigen::Ref<const ConfigBatch>& Q, Eigen::Ref<PoseBatch> T_out) const;
  void jacobian_batch(const Eigen::Ref<const ConfigBatch>& Q,
                      Eigen::Ref<JacobianBatch> J_out) const;
  void manipulability_batch(const Eigen::Ref<const ConfigBatch>& Q,
                            Eigen::Ref<ScalarBatch> M_out) const;
  void penalty_batch(const Eigen::Ref<const ConfigBatch>& Q, double k,
                     Eigen::Ref<ScalarBatch> P_out) const;
  // FK, Jacobian and C = P M in one pass; T_out and J_out may be empty (0 rows) to skip them.
  // Batches of at least kParallelBatch rows are split over `threads` OpenMP threads (0: all
  // cores); each row is computed alone, so the result does not depend on the thread count.
  static constexpr Eigen::Index kParallelBatch = 4096;
  void evaluate_batch(const Eigen::Ref<const ConfigBatch>& Q, double k, Eigen::Ref<PoseBatch> T_out,
                      Eigen::Ref<JacobianBatch> J_out, Eigen::Ref<ScalarBatch> M_out,
                      Eigen::Ref<ScalarBatch> P_out, Eigen::Ref<ScalarBatch> C_out,
                      int threads = 1) const;

  // One seed row per target, or a single row used for every target. Target i draws its
  // restarts from random stream streams[i] (its index i when streams is null): a subset of a
  // batch solved with its indices in the batch gets the batch's results.
  IkBatchResult ik_batch(const Eigen::Ref<const PoseBatch>& T_targets,
                         const Eigen::Ref<const ConfigBatch>& seeds, const IkOptions& options,
                         const std::uint64_t* streams = nullptr) const;

  // One seed row per candidate (e.g. warm starts from a neighbouring object position), or a
  // single row (the current or preferred configuration) used for every candidate.
  SearchResult search(const Eigen::Ref<const PoseBatch>& T_candidates,
                      const Eigen::Ref<const ConfigBatch>& seeds,
                      const SearchOptions& options) const;

 private:
  enum class AxisKind : std::uint8_t { kX, kY, kZ, kGeneral };
  struct Joint {
    Eigen::Matrix3d R_parent_joint;
    Eigen::Vector3d p_parent_joint;
    Eigen::Vector3d axis;  // unit
    AxisKind kind;
    double sign;  // +1 or -1 for an axis along +/- a base vector
    // When R_parent_joint is a signed permutation (the usual case in robot descriptions),
    // column c of R * R_parent_joint is column_sign[c] * R.col(column_of[c]): no products.
    bool permutation;
    std::array<int, 3> column_of;
    std::array<double, 3> column_sign;
  };

  std::array<Joint, kDof> joints_;
  Eigen::Matrix3d R_last_ee_;
  Eigen::Vector3d p_last_ee_;
  Config lower_;
  Config upper_;
  Config inv_range2_;  // 1 / (upper - lower)^2, for eq. (9)
  double reach_m_ = 0.0;
  double wrist_reach_m_ = 0.0;
};

}  // namespace sharedgrasp::kinematics
