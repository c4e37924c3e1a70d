#include "kinematics.h"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#else
inline int omp_get_max_threads() { return 1; }
#endif

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace sharedgrasp::kinematics {
namespace {

using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;

// SplitMix64 (Steele, Lea and Flood, OOPSLA 2014): a small, seedable generator. Each target
// draws from its own stream (seed, index in the batch), so its result does not depend on the
// targets solved before it.
class Rng {
 public:
  Rng(std::uint64_t seed, std::uint64_t stream)
      : state_(seed ^ (stream * 0x9E3779B97F4A7C15ULL + 0xD1B54A32D192ED03ULL)) {
    next();
  }
  std::uint64_t next() {
    std::uint64_t z = (state_ += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }

 private:
  std::uint64_t state_;
};

void require(bool ok, const std::string& message) {
  if (!ok) throw std::invalid_argument(message);
}

bool is_rigid(const Pose& T) {
  if (!T.allFinite()) return false;
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const bool orthonormal =
      (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-9;
  const bool bottom = T.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1), 1e-12);
  return orthonormal && R.determinant() > 0 && bottom;
}

// Rotation vector of R (the SO(3) log map), robust near pi through the quaternion.
Eigen::Vector3d log_rotation(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

// sin and cos together, to about 1 ulp for |x| < 1e5: reduction by multiples of pi/2 (pi/2 in
// three parts, Cody and Waite 1980) and the minimax kernels of fdlibm's k_sin.c / k_cos.c
// (Sun Microsystems 1993) on [-pi/4, pi/4]. Branch-free; on x86-64 two angles at a time in
// SSE2 (part of the x86-64 baseline), several times faster than libm's sin and cos.
constexpr double kTwoOverPi = 0.63661977236758134308;
constexpr double kPio2Hi = 1.57079632673412561417e+00;
constexpr double kPio2Mid = 6.07710050650619224932e-11;
constexpr double kPio2Lo = 2.02226624879595063154e-21;
constexpr double kRound = 6755399441055744.0;  // 1.5 * 2^52: adding it rounds to an integer
constexpr double kS1 = -1.66666666666666324348e-01, kS2 = 8.33333333332248946124e-03,
                 kS3 = -1.98412698298579493134e-04, kS4 = 2.75573137070700676789e-06,
                 kS5 = -2.50507602534068634195e-08, kS6 = 1.58969099521155010221e-10;
constexpr double kC1 = 4.16666666666666019037e-02, kC2 = -1.38888888888741095749e-03,
                 kC3 = 2.48015872894767294178e-05, kC4 = -2.75573143513906633035e-07,
                 kC5 = 2.08757232129817482790e-09, kC6 = -1.13596475577881948265e-11;

inline void sincos_fast(double x, double* sin_out, double* cos_out) {
  const double k = (x * kTwoOverPi + kRound) - kRound;
  const double r = ((x - k * kPio2Hi) - k * kPio2Mid) - k * kPio2Lo;
  const double z = r * r;
  const double s = r + r * z * (kS1 + z * (kS2 + z * (kS3 + z * (kS4 + z * (kS5 + z * kS6)))));
  const double c =
      1.0 - 0.5 * z + z * z * (kC1 + z * (kC2 + z * (kC3 + z * (kC4 + z * (kC5 + z * kC6)))));
  const long long quadrant = static_cast<long long>(k) & 3;
  const double s_swapped = (quadrant & 1) ? c : s;
  const double c_swapped = (quadrant & 1) ? s : c;
  *sin_out = (quadrant & 2) ? -s_swapped : s_swapped;
  *cos_out = ((quadrant + 1) & 2) ? -c_swapped : c_swapped;
}

#if defined(__SSE2__)
// The same for two angles in one SSE2 register.
inline void sincos_fast2(__m128d x, __m128d* sin_out, __m128d* cos_out) {
  const __m128d shifted = _mm_add_pd(_mm_mul_pd(x, _mm_set1_pd(kTwoOverPi)), _mm_set1_pd(kRound));
  const __m128i quadrant = _mm_castpd_si128(shifted);  // k mod 4 in the low mantissa bits
  const __m128d k = _mm_sub_pd(shifted, _mm_set1_pd(kRound));
  __m128d r = _mm_sub_pd(x, _mm_mul_pd(k, _mm_set1_pd(kPio2Hi)));
  r = _mm_sub_pd(r, _mm_mul_pd(k, _mm_set1_pd(kPio2Mid)));
  r = _mm_sub_pd(r, _mm_mul_pd(k, _mm_set1_pd(kPio2Lo)));
  const __m128d z = _mm_mul_pd(r, r);
  auto horner = [&z](__m128d acc, double coefficient) {
    return _mm_add_pd(_mm_set1_pd(coefficient), _mm_mul_pd(z, acc));
  };
  __m128d ps = horner(_mm_set1_pd(kS6), kS5);
  ps = horner(horner(horner(horner(ps, kS4), kS3), kS2), kS1);
  const __m128d s = _mm_add_pd(r, _mm_mul_pd(_mm_mul_pd(r, z), ps));
  __m128d pc = horner(_mm_set1_pd(kC6), kC5);
  pc = horner(horner(horner(horner(pc, kC4), kC3), kC2), kC1);
  const __m128d c = _mm_add_pd(_mm_sub_pd(_mm_set1_pd(1.0), _mm_mul_pd(_mm_set1_pd(0.5), z)),
                               _mm_mul_pd(_mm_mul_pd(z, z), pc));
  // quadrant & 1 swaps sin and cos; quadrant & 2 negates sin, (quadrant + 1) & 2 negates cos.
  const __m128i one = _mm_set1_epi64x(1), two = _mm_set1_epi64x(2);
  const __m128i odd32 = _mm_cmpeq_epi32(_mm_and_si128(quadrant, one), one);
  const __m128d swap = _mm_castsi128_pd(_mm_shuffle_epi32(odd32, _MM_SHUFFLE(2, 2, 0, 0)));
  const __m128d s_swapped = _mm_or_pd(_mm_and_pd(swap, c), _mm_andnot_pd(swap, s));
  const __m128d c_swapped = _mm_or_pd(_mm_and_pd(swap, s), _mm_andnot_pd(swap, c));
  const __m128i sin_sign = _mm_slli_epi64(_mm_and_si128(quadrant, two), 62);
  const __m128i cos_sign = _mm_slli_epi64(_mm_and_si128(_mm_add_epi64(quadrant, one), two), 62);
  *sin_out = _mm_xor_pd(s_swapped, _mm_castsi128_pd(sin_sign));
  *cos_out = _mm_xor_pd(c_swapped, _mm_castsi128_pd(cos_sign));
}
#endif

// sin and cos of all joint angles; libm for angles too large for the three-part reduction.
inline void sincos_config(const Config& q, double* sin_q, double* cos_q) {
  if (!(q.cwiseAbs().maxCoeff() < 1e5)) {
    for (int j = 0; j < kDof; ++j) {
      sin_q[j] = std::sin(q[j]);
      cos_q[j] = std::cos(q[j]);
    }
    return;
  }
#if defined(__SSE2__)
  int j = 0;
  for (; j + 1 < kDof; j += 2) {
    __m128d s, c;
    sincos_fast2(_mm_loadu_pd(q.data() + j), &s, &c);
    _mm_storeu_pd(sin_q + j, s);
    _mm_storeu_pd(cos_q + j, c);
  }
  for (; j < kDof; ++j) sincos_fast(q[j], &sin_q[j], &cos_q[j]);
#else
  for (int j = 0; j < kDof; ++j) sincos_fast(q[j], &sin_q[j], &cos_q[j]);
#endif
}

Config random_config(Rng& rng, const Config& lower, const Config& upper) {
  Config q;
  for (int j = 0; j < kDof; ++j) q[j] = lower[j] + rng.uniform() * (upper[j] - lower[j]);
  return q;
}

// Error below the tolerances counts as 1; the worse of position and rotation.
double normalized_error(double pos_err_m, double rot_err_rad, const IkOptions& o) {
  return std::max(pos_err_m / o.tol_pos_m, rot_err_rad / o.tol_rot_rad);
}

// dq = J^T (J J^T + lambda2 I)^-1 e through an unrolled Cholesky factorisation of the 6x6
// (positive definite for lambda2 > 0) matrix.
Config damped_step(const Jacobian& J, const Vector6d& e, double lambda2) {
  double A[6][6] = {};
  for (int k = 0; k < kDof; ++k) {
    const double* col = J.col(k).data();
    for (int i = 0; i < 6; ++i) {
      for (int j = 0; j <= i; ++j) A[i][j] += col[i] * col[j];
    }
  }
  double L[6][6];
  double inv_diag[6];
  for (int j = 0; j < 6; ++j) {
    double d = A[j][j] + lambda2;
    for (int k = 0; k < j; ++k) d -= L[j][k] * L[j][k];
    L[j][j] = std::sqrt(d);
    const double inv = 1.0 / L[j][j];
    inv_diag[j] = inv;
    for (int i = j + 1; i < 6; ++i) {
      double v = A[i][j];
      for (int k = 0; k < j; ++k) v -= L[i][k] * L[j][k];
      L[i][j] = v * inv;
    }
  }
  double y[6];
  for (int i = 0; i < 6; ++i) {
    double v = e[i];
    for (int k = 0; k < i; ++k) v -= L[i][k] * y[k];
    y[i] = v * inv_diag[i];
  }
  Vector6d x;
  for (int i = 5; i >= 0; --i) {
    double v = y[i];
    for (int k = i + 1; k < 6; ++k) v -= L[k][i] * x[k];
    x[i] = v * inv_diag[i];
  }
  return J.transpose() * x;
}

}  // namespace

ArmChain::ArmChain(const ChainParameters& params) {
  for (int j = 0; j < kDof; ++j) {
    const std::string name = "joint " + std::to_string(j + 1);
    require(
        is_rigid(params.joint_placements[j]),
        name +
            " placement must be a finite rigid transform (orthonormal rotation, last row 0 0 0 1)");
    require(params.axes[j].allFinite() && params.axes[j].norm() > 1e-12,
            name + " axis must be finite and non-zero");
    require(std::isfinite(params.lower[j]) && std::isfinite(params.upper[j]) &&
                params.lower[j] < params.upper[j],
            name + " limits must be finite with lower < upper");
    Joint& joint = joints_[j];
    joint.R_parent_joint = params.joint_placements[j].topLeftCorner<3, 3>();
    joint.p_parent_joint = params.joint_placements[j].topRightCorner<3, 1>();
    joint.axis = params.axes[j].normalized();
    joint.kind = AxisKind::kGeneral;
    joint.sign = 1.0;
    joint.permutation = true;
    for (int c = 0; c < 3; ++c) {
      int row = -1;
      for (int r = 0; r < 3; ++r) {
        const double v = joint.R_parent_joint(r, c);
        if (std::abs(std::abs(v) - 1.0) < 1e-15) {
          row = r;
        } else if (std::abs(v) > 1e-15) {
          joint.permutation = false;
        }
      }
      if (row < 0) joint.permutation = false;
      joint.column_of[c] = std::max(row, 0);
      joint.column_sign[c] = row < 0 ? 0.0 : (joint.R_parent_joint(row, c) > 0 ? 1.0 : -1.0);
    }
    for (int k = 0; k < 3; ++k) {
      if (std::abs(std::abs(joint.axis[k]) - 1.0) < 1e-15) {
        joint.kind = static_cast<AxisKind>(k);
        joint.sign = joint.axis[k] > 0 ? 1.0 : -1.0;
      }
    }
  }
  require(is_rigid(params.T_last_ee), "T_last_ee must be a finite rigid transform");
  R_last_ee_ = params.T_last_ee.topLeftCorner<3, 3>();
  p_last_ee_ = params.T_last_ee.topRightCorner<3, 1>();
  lower_ = params.lower;
  upper_ = params.upper;
  inv_range2_ = (upper_ - lower_).array().square().inverse().matrix();
  wrist_reach_m_ = 0.0;
  for (int j = 1; j < kDof; ++j) wrist_reach_m_ += joints_[j].p_parent_joint.norm();
  reach_m_ = wrist_reach_m_ + p_last_ee_.norm();
}

bool ArmChain::within_reach(const Pose& T_base_target) const {
  const Eigen::Vector3d& p_joint1 = joints_[0].p_parent_joint;
  const Eigen::Matrix3d R_target = T_base_target.topLeftCorner<3, 3>();
  const Eigen::Vector3d p_target = T_base_target.topRightCorner<3, 1>();
  // Last joint's origin: p_target - R_target R_last_ee^T p_last_ee.
  const Eigen::Vector3d p_wrist = p_target - R_target * (R_last_ee_.transpose() * p_last_ee_);
  return (p_target - p_joint1).norm() <= reach_m_ && (p_wrist - p_joint1).norm() <= wrist_reach_m_;
}

void ArmChain::forward(const Config& q, Pose* T_base_ee, Jacobian* J) const {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Matrix<double, 3, kDof> origins;
  Eigen::Matrix<double, 3, kDof> axes;
  double sin_q[kDof], cos_q[kDof];
  sincos_config(q, sin_q, cos_q);
  for (int j = 0; j < kDof; ++j) {
    const Joint& joint = joints_[j];
    p += R * joint.p_parent_joint;
    if (joint.permutation) {
      const Eigen::Matrix3d R_prev = R;
      for (int c = 0; c < 3; ++c) R.col(c) = joint.column_sign[c] * R_prev.col(joint.column_of[c]);
    } else {
      R = R * joint.R_parent_joint;
    }
    origins.col(j) = p;
    const double c = cos_q[j];
    const double s = joint.sign * sin_q[j];
    // R <- R * Rot(axis, q): for an axis along a base vector only two columns change.
    switch (joint.kind) {
      case AxisKind::kX: {
        axes.col(j) = joint.sign * R.col(0);
        const Eigen::Vector3d c1 = R.col(1), c2 = R.col(2);
        R.col(1) = c * c1 + s * c2;
        R.col(2) = c * c2 - s * c1;
        break;
      }
      case AxisKind::kY: {
        axes.col(j) = joint.sign * R.col(1);
        const Eigen::Vector3d c0 = R.col(0), c2 = R.col(2);
        R.col(0) = c * c0 - s * c2;
        R.col(2) = c * c2 + s * c0;
        break;
      }
      case AxisKind::kZ: {
        axes.col(j) = joint.sign * R.col(2);
        const Eigen::Vector3d c0 = R.col(0), c1 = R.col(1);
        R.col(0) = c * c0 + s * c1;
        R.col(1) = c * c1 - s * c0;
        break;
      }
      case AxisKind::kGeneral: {
        // Rodrigues: Rot(a, q) = c I + s [a]x + (1 - c) a a^T, here with s unsigned.
        const Eigen::Vector3d& a = joint.axis;
        const double sq = sin_q[j];
        Eigen::Matrix3d K;
        K << 0, -a.z(), a.y(), a.z(), 0, -a.x(), -a.y(), a.x(), 0;
        const Eigen::Vector3d Ra = R * a;
        axes.col(j) = Ra;
        R = c * R + sq * (R * K) + (1.0 - c) * Ra * a.transpose();
        break;
      }
    }
  }
  const Eigen::Vector3d p_ee = p + R * p_last_ee_;
  if (T_base_ee != nullptr) {
    T_base_ee->setIdentity();
    T_base_ee->topLeftCorner<3, 3>() = R * R_last_ee_;
    T_base_ee->topRightCorner<3, 1>() = p_ee;
  }
  if (J != nullptr) {
    for (int j = 0; j < kDof; ++j) {
      const Eigen::Vector3d z = axes.col(j);
      J->block<3, 1>(0, j) = z.cross(p_ee - origins.col(j));
      J->block<3, 1>(3, j) = z;
    }
  }
}

double ArmChain::manipulability(const Jacobian& J) {
  // eq. (8): M = sqrt(det(J J^T)) = prod_i |r_i|, the r_i being the rows of J orthogonalised in
  // turn (modified Gram-Schmidt; det(J J^T) = det(R R^T) for J = R Q). Working on J itself
  // rather than factorising J J^T (LDLT/Cholesky) avoids squaring the condition number: near
  // singular configurations J J^T loses about 1e-10 relative accuracy, this keeps about 1e-13.
  double V[6][kDof];
  for (int i = 0; i < 6; ++i) {
    for (int k = 0; k < kDof; ++k) V[i][k] = J(i, k);
  }
  double det = 1.0;
  for (int i = 0; i < 6; ++i) {
    double n2 = 0.0;
    for (int k = 0; k < kDof; ++k) n2 += V[i][k] * V[i][k];
    det *= n2;
    if (!(n2 > 0.0)) return 0.0;
    const double inv_n2 = 1.0 / n2;
    for (int j = i + 1; j < 6; ++j) {
      double dot = 0.0;
      for (int k = 0; k < kDof; ++k) dot += V[j][k] * V[i][k];
      const double f = dot * inv_n2;
      for (int k = 0; k < kDof; ++k) V[j][k] -= f * V[i][k];
    }
  }
  return std::sqrt(det);
}

double ArmChain::penalty(const Config& q, double k) const {
  // eq. (9): P = 1 - exp(-k prod_j (q_j - l_j^-)(l_j^+ - q_j) / (l_j^+ - l_j^-)^2).
  double product = 1.0;
  for (int j = 0; j < kDof; ++j) {
    const double factor = (q[j] - lower_[j]) * (upper_[j] - q[j]) * inv_range2_[j];
    product *= std::max(factor, 0.0);
  }
  return -std::expm1(-k * product);
}

IkSolution ArmChain::solve_ik(const Pose& T_target, const Config& q_seed, const IkOptions& o,
                              std::uint64_t stream) const {
  Rng rng(o.seed, stream);
  // Beyond the reach bound no restart can succeed: one attempt gives the best effort.
  const int max_restarts = within_reach(T_target) ? o.restarts : 0;
  const Eigen::Matrix3d R_target = T_target.topLeftCorner<3, 3>();
  const Eigen::Vector3d p_target = T_target.topRightCorner<3, 1>();
  IkSolution best;
  double best_metric = std::numeric_limits<double>::infinity();
  Config q = q_seed.cwiseMax(lower_).cwiseMin(upper_);
  double attempt_best = std::numeric_limits<double>::infinity();
  int since_progress = 0;
  Pose T;
  Jacobian J;
  for (int iter = 0; iter <= o.max_iters; ++iter) {
    forward(q, &T, &J);
    Vector6d e;
    e.head<3>() = p_target - T.topRightCorner<3, 1>();
    e.tail<3>() = log_rotation(R_target * T.topLeftCorner<3, 3>().transpose());
    const double pos_err = e.head<3>().norm();
    const double rot_err = e.tail<3>().norm();
    const double metric = normalized_error(pos_err, rot_err, o);
    if (metric < best_metric) {
      best_metric = metric;
      best.q = q;
      best.pos_err_m = pos_err;
      best.rot_err_rad = rot_err;
    }
    best.iterations = iter;
    if (metric <= 1.0) {
      best.success = true;
      return best;
    }
    if (iter == o.max_iters) break;
    // Restart from a random configuration after a stall (no 1 % progress in stall_iters).
    if (metric < 0.99 * attempt_best) {
      attempt_best = metric;
      since_progress = 0;
    } else if (++since_progress >= o.stall_iters) {
      if (best.restarts >= max_restarts) break;
      ++best.restarts;
      q = random_config(rng, lower_, upper_);
      attempt_best = std::numeric_limits<double>::infinity();
      since_progress = 0;
      continue;
    }
    // Damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e.
    double lambda2 = o.damping_bias + o.damping_error * 0.5 * e.squaredNorm();
    if (o.damping_singular > 0.0) {
      const double M = manipulability(J);
      if (M < o.singular_manipulability) {
        const double r = 1.0 - M / o.singular_manipulability;
        lambda2 += o.damping_singular * r * r;
      }
    }
    Config dq = damped_step(J, e, lambda2);
    // Joints at a limit that the step pushes outward are taken out of the task (their columns
    // zeroed) and the step is solved again for the others, so clamping does not stall it.
    for (int pass = 0; pass < 2; ++pass) {
      bool locked = false;
      for (int j = 0; j < kDof; ++j) {
        if ((q[j] <= lower_[j] && dq[j] < 0.0) || (q[j] >= upper_[j] && dq[j] > 0.0)) {
          J.col(j).setZero();
          locked = true;
        }
      }
      if (!locked) break;
      dq = damped_step(J, e, lambda2);
    }
    const double largest = dq.cwiseAbs().maxCoeff();
    if (largest > o.max_step_rad) dq *= o.max_step_rad / largest;
    q = (q + dq).cwiseMax(lower_).cwiseMin(upper_);
  }
  return best;
}

void ArmChain::fk_batch(const Eigen::Ref<const ConfigBatch>& Q, Eigen::Ref<PoseBatch> T_out) const {
  Pose T;
  for (Eigen::Index i = 0; i < Q.rows(); ++i) {
    forward(Q.row(i).transpose(), &T, nullptr);
    Eigen::Map<RowPose>(T_out.row(i).data()) = T;
  }
}

void ArmChain::jacobian_batch(const Eigen::Ref<const ConfigBatch>& Q,
                              Eigen::Ref<JacobianBatch> J_out) const {
  Jacobian J;
  for (Eigen::Index i = 0; i < Q.rows(); ++i) {
    forward(Q.row(i).transpose(), nullptr, &J);
    Eigen::Map<RowJacobian>(J_out.row(i).data()) = J;
  }
}

void ArmChain::manipulability_batch(const Eigen::Ref<const ConfigBatch>& Q,
                                    Eigen::Ref<ScalarBatch> M_out) const {
  Jacobian J;
  for (Eigen::Index i = 0; i < Q.rows(); ++i) {
    forward(Q.row(i).transpose(), nullptr, &J);
    M_out[i] = manipulability(J);
  }
}

void ArmChain::penalty_batch(const Eigen::Ref<const ConfigBatch>& Q, double k,
                             Eigen::Ref<ScalarBatch> P_out) const {
  for (Eigen::Index i = 0; i < Q.rows(); ++i) P_out[i] = penalty(Q.row(i).transpose(), k);
}

void ArmChain::evaluate_batch(const Eigen::Ref<const ConfigBatch>& Q, double k,
                              Eigen::Ref<PoseBatch> T_out, Eigen::Ref<JacobianBatch> J_out,
                              Eigen::Ref<ScalarBatch> M_out, Eigen::Ref<ScalarBatch> P_out,
                              Eigen::Ref<ScalarBatch> C_out, int threads) const {
  const bool want_T = T_out.rows() > 0;
  const bool want_J = J_out.rows() > 0;
  const Eigen::Index n = Q.rows();
  const int n_threads = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for schedule(static) \
    num_threads(n_threads) if (n >= kParallelBatch && n_threads > 1)
  for (Eigen::Index i = 0; i < n; ++i) {
    Pose T;
    Jacobian J;
    const Config q = Q.row(i).transpose();
    forward(q, &T, &J);
    const double M = manipulability(J);
    const double P = penalty(q, k);
    M_out[i] = M;
    P_out[i] = P;
    C_out[i] = P * M;  // eq. (10)
    if (want_T) Eigen::Map<RowPose>(T_out.row(i).data()) = T;
    if (want_J) Eigen::Map<RowJacobian>(J_out.row(i).data()) = J;
  }
}

IkBatchResult ArmChain::ik_batch(const Eigen::Ref<const PoseBatch>& T_targets,
                                 const Eigen::Ref<const ConfigBatch>& seeds,
                                 const IkOptions& options, const std::uint64_t* streams) const {
  const Eigen::Index n = T_targets.rows();
  require(seeds.rows() == 1 || seeds.rows() == n, "seeds must have one row or one row per target");
  IkBatchResult out;
  out.q.resize(n, kDof);
  out.success.resize(n);
  out.pos_err_m.resize(n);
  out.rot_err_rad.resize(n);
  out.iterations.resize(n);
  out.restarts.resize(n);
  const int n_threads = options.threads > 0 ? options.threads : omp_get_max_threads();
#pragma omp parallel for schedule(dynamic, 4) num_threads(n_threads) if (n > 1 && n_threads > 1)
  for (Eigen::Index i = 0; i < n; ++i) {
    const Pose T = Eigen::Map<const RowPose>(T_targets.row(i).data());
    const Config seed = seeds.row(seeds.rows() == 1 ? 0 : i).transpose();
    const IkSolution s =
        solve_ik(T, seed, options, streams ? streams[i] : static_cast<std::uint64_t>(i));
    out.q.row(i) = s.q.transpose();
    out.success[i] = s.success;
    out.pos_err_m[i] = s.pos_err_m;
    out.rot_err_rad[i] = s.rot_err_rad;
    out.iterations[i] = s.iterations;
    out.restarts[i] = s.restarts;
  }
  return out;
}

SearchResult ArmChain::search(const Eigen::Ref<const PoseBatch>& T_candidates,
                              const Eigen::Ref<const ConfigBatch>& seeds,
                              const SearchOptions& options) const {
  const Eigen::Index n = T_candidates.rows();
  require(seeds.rows() == 1 || seeds.rows() == n,
          "seeds must have one row or one row per candidate");
  require(std::isfinite(options.k) && options.k > 0.0, "k must be finite and > 0");
  const int samples = std::max(options.self_motion_samples, 0);
  SearchResult out;
  out.q.resize(n, kDof);
  out.reachable.resize(n);
  out.manipulability.resize(n);
  out.penalty.resize(n);
  out.penalized.resize(n);
  out.score.resize(n);
  // Self-motion samples start at random configurations and do not restart: a sample that does not
  // converge simply does not count.
  IkOptions sample_options = options.ik;
  sample_options.restarts = 0;
  const Config central_lower = lower_ + 0.25 * (upper_ - lower_);
  const Config central_upper = upper_ - 0.25 * (upper_ - lower_);
  const int n_threads = options.ik.threads > 0 ? options.ik.threads : omp_get_max_threads();
#pragma omp parallel for schedule(dynamic, 4) num_threads(n_threads) if (n > 1 && n_threads > 1)
  for (Eigen::Index i = 0; i < n; ++i) {
    // Each candidate's own Jacobian and helpers: candidates are independent (threads).
    Jacobian J;
    auto score_of = [&](const Config& q, double* M, double* P) {
      forward(q, nullptr, &J);
      *M = manipulability(J);
      *P = penalty(q, options.k);
      return options.use_penalty ? *P * *M : *M;
    };
    // The score's gradient (forward differences, backward at an upper limit) projected on the
    // null space of J, I - J^T (J J^T)^-1 J, and normalised: the uphill direction of the
    // self-motion, along which the end-effector does not move to first order.
    IkOptions refine_options = sample_options;
    refine_options.max_iters = std::min(refine_options.max_iters, 30);
    auto null_space_gradient = [&](const Config& q) {
      double M0 = 0.0, P0 = 0.0;
      const double s0 = score_of(q, &M0, &P0);
      const Jacobian J0 = J;
      Config gradient;
      for (int j = 0; j < kDof; ++j) {
        const double h = q[j] + 1e-6 <= upper_[j] ? 1e-6 : -1e-6;
        Config qh = q;
        qh[j] += h;
        double Mh = 0.0, Ph = 0.0;
        gradient[j] = (score_of(qh, &Mh, &Ph) - s0) / h;
      }
      const Vector6d Jg = J0 * gradient;
      Config direction = gradient - damped_step(J0, Jg, 1e-9);
      const double norm = direction.norm();
      return norm > 0.0 ? Config(direction / norm) : Config(Config::Zero());
    };
    const Pose T = Eigen::Map<const RowPose>(T_candidates.row(i).data());
    const Config q_seed = seeds.row(seeds.rows() == 1 ? 0 : i).transpose();
    // Streams: the first solve uses the candidate's index, as ik_batch does, so it is the plain IK
    // from the seed; the self-motion samples use streams of their own.
    const std::uint64_t stream = static_cast<std::uint64_t>(i);
    // A candidate beyond the reach bound is unreachable without any iteration.
    IkSolution best;
    if (within_reach(T)) {
      best = solve_ik(T, q_seed, options.ik, stream);
    } else {
      best.q = q_seed.cwiseMax(lower_).cwiseMin(upper_);
    }
    double M = 0.0, P = 0.0;
    double best_score = score_of(best.q, &M, &P);
    double best_M = M, best_P = P;
    double climb_step = 0.2;  // [rad] along the unit self-motion direction
    // Self-motion samples start in the central half of every joint range: P (eq. 9) favours
    // centred joints, and seeds there land on the high-C branches of the self-motion more often
    // (on a test pose, 33 % of converged solutions within 10 % of the best C, against 22 % from
    // seeds over the whole range).
    if (best.success) {
      // The arm is redundant: C depends on where on the self-motion the solution lands. Solve again
      // from random seeds and keep the converged solution with the highest score.
      Rng rng(options.ik.seed, stream | (std::uint64_t{1} << 63));
      for (int s = 0; s < samples; ++s) {
        const Config q0 = random_config(rng, central_lower, central_upper);
        const IkSolution sol =
            solve_ik(T, q0, sample_options, stream | (static_cast<std::uint64_t>(s + 1) << 40));
        if (!sol.success) continue;
        const double score = score_of(sol.q, &M, &P);
        if (score > best_score) {
          best = sol;
          best_score = score;
          best_M = M;
          best_P = P;
        }
      }
      // Then climb the self-motion from the best solution (a local maximum of the score).
      for (int step = 0; step < options.refine_steps && climb_step > 1e-3; ++step) {
        const Config direction = null_space_gradient(best.q);
        if (!direction.allFinite() || direction.isZero()) break;
        const Config q0 = (best.q + climb_step * direction).cwiseMax(lower_).cwiseMin(upper_);
        const IkSolution sol = solve_ik(T, q0, refine_options, stream);
        const double score = sol.success ? score_of(sol.q, &M, &P) : -1.0;
        if (score > best_score) {
          best = sol;
          best_score = score;
          best_M = M;
          best_P = P;
          climb_step *= 1.5;
        } else {
          climb_step *= 0.5;
        }
      }
    }
    out.q.row(i) = best.q.transpose();
    out.reachable[i] = best.success;
    out.manipulability[i] = best_M;
    out.penalty[i] = best_P;
    out.penalized[i] = best_P * best_M;  // eq. (10)
    out.score[i] = best.success ? best_score : std::numeric_limits<double>::quiet_NaN();
  }
  std::vector<int> order;
  for (Eigen::Index i = 0; i < n; ++i) {
    if (out.reachable[i]) order.push_back(static_cast<int>(i));
  }
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return out.score[a] > out.score[b]; });
  out.order =
      Eigen::Map<const Eigen::VectorXi>(order.data(), static_cast<Eigen::Index>(order.size()));
  out.best_index = order.empty() ? -1 : order.front();
  return out;
}

std::string IkBatchResult::repr() const {
  std::ostringstream s;
  const Eigen::Index n = q.rows();
  const Eigen::Index ok = success.count();
  s << "IkBatchResult(n=" << n << ", success=" << ok << "/" << n;
  if (n > 0) {
    s << ", max_pos_err_m=" << pos_err_m.maxCoeff()
      << ", max_rot_err_rad=" << rot_err_rad.maxCoeff()
      << ", mean_iterations=" << iterations.cast<double>().mean();
  }
  s << ")";
  return s.str();
}

std::string SearchResult::repr() const {
  std::ostringstream s;
  s << "SearchResult(n=" << q.rows() << ", reachable=" << reachable.count() << ", best_index=";
  if (best_index < 0) {
    s << "None";
  } else {
    s << best_index << ", best_score=" << score[best_index];
  }
  s << ")";
  return s.str();
}

}  // namespace sharedgrasp::kinematics
