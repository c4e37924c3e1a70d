// Bindings of the kinematics kernels (cpp/kinematics.h): numpy in and out, strict checks of
// shape, dtype and finiteness at this boundary, the GIL released during batch calls.
#include "kinematics.h"

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/LU>
#include <cmath>
#include <sstream>
#include <string>
#include <vector>

#include "bindings/areas.h"
#include "tracking.h"

namespace py = pybind11;
namespace kin = sharedgrasp::kinematics;

namespace sharedgrasp::bindings {
namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::string shape_text(const py::array& a) {
  std::ostringstream s;
  s << "(";
  for (py::ssize_t d = 0; d < a.ndim(); ++d) s << (d ? ", " : "") << a.shape(d);
  s << (a.ndim() == 1 ? ",)" : ")");
  return s.str();
}

std::string expected_text(const std::vector<py::ssize_t>& shape) {
  std::ostringstream s;
  s << "(";
  for (std::size_t d = 0; d < shape.size(); ++d) {
    s << (d ? ", " : "");
    if (shape[d] < 0) {
      s << "N";
    } else {
      s << shape[d];
    }
  }
  s << (shape.size() == 1 ? ",)" : ")");
  return s.str();
}

// A float64 array of the given shape (-1: any length) with finite values, C-contiguous.
Array checked(const py::handle& obj, const char* name, const std::vector<py::ssize_t>& shape) {
  const std::string expected = expected_text(shape);
  if (!py::isinstance<py::array>(obj)) {
    throw py::value_error(std::string(name) + " must be a numpy float64 array of shape " +
                          expected + ", got " +
                          std::string(py::str(py::type::of(obj).attr("__name__"))));
  }
  const auto a = py::reinterpret_borrow<py::array>(obj);
  if (!a.dtype().is(py::dtype::of<double>())) {
    throw py::value_error(std::string(name) + " must have dtype float64, got " +
                          std::string(py::str(a.dtype())));
  }
  bool ok = a.ndim() == static_cast<py::ssize_t>(shape.size());
  for (py::ssize_t d = 0; ok && d < a.ndim(); ++d) ok = shape[d] < 0 || a.shape(d) == shape[d];
  if (!ok)
    throw py::value_error(std::string(name) + " must be " + expected + ", got " + shape_text(a));
  Array c = Array::ensure(a);
  const double* data = c.data();
  for (py::ssize_t i = 0; i < c.size(); ++i) {
    if (!std::isfinite(data[i])) {
      throw py::value_error(std::string(name) +
                            " contains non-finite values (NaN or inf) at flat index " +
                            std::to_string(i));
    }
  }
  return c;
}

void check_rigid(const Array& T, const char* name) {
  const py::ssize_t n = T.shape(0);
  for (py::ssize_t i = 0; i < n; ++i) {
    const kin::RowPose M = Eigen::Map<const kin::RowPose>(T.data() + 16 * i);
    const Eigen::Matrix3d R = M.topLeftCorner<3, 3>();
    const double orth = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
    const bool bottom = (M.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() < 1e-9;
    if (orth > 1e-6 || R.determinant() < 0 || !bottom) {
      throw py::value_error(
          std::string(name) + "[" + std::to_string(i) +
          "] is not a rigid transform (rotation orthonormal to 1e-6, det +1, last row 0 0 0 1)");
    }
  }
}

Eigen::Map<const kin::ConfigBatch> config_map(const Array& a) {
  return {a.data(), a.shape(0), kin::kDof};
}
Eigen::Map<const kin::PoseBatch> pose_map(const Array& a) { return {a.data(), a.shape(0), 16}; }

kin::ChainParameters make_parameters(const py::object& placements, const py::object& axes,
                                     const py::object& T_last_ee, const py::object& lower,
                                     const py::object& upper) {
  const Array P = checked(placements, "joint_placements", {kin::kDof, 4, 4});
  const Array A = checked(axes, "axes", {kin::kDof, 3});
  const Array E = checked(T_last_ee, "T_last_ee", {4, 4});
  const Array L = checked(lower, "lower", {kin::kDof});
  const Array U = checked(upper, "upper", {kin::kDof});
  kin::ChainParameters params;
  for (int j = 0; j < kin::kDof; ++j) {
    params.joint_placements[j] = Eigen::Map<const kin::RowPose>(P.data() + 16 * j);
    params.axes[j] = Eigen::Map<const Eigen::Vector3d>(A.data() + 3 * j);
  }
  params.T_last_ee = Eigen::Map<const kin::RowPose>(E.data());
  params.lower = Eigen::Map<const kin::Config>(L.data());
  params.upper = Eigen::Map<const kin::Config>(U.data());
  return params;
}

void check_k(double k) {
  if (!std::isfinite(k) || k <= 0.0)
    throw py::value_error("k must be finite and > 0, got " + std::to_string(k));
}

// None -> empty (each target's index); else (n,) integers >= 0.
std::vector<std::uint64_t> checked_streams(const py::object& obj, py::ssize_t n) {
  if (obj.is_none()) return {};
  if (!py::isinstance<py::array>(obj))
    throw py::value_error("streams must be a numpy integer array of shape (N,) or None");
  auto arr = py::reinterpret_borrow<py::array>(obj);
  if (arr.ndim() != 1 || arr.shape(0) != n)
    throw py::value_error("streams must be (" + std::to_string(n) + ",), got " + shape_text(arr));
  if (arr.dtype().kind() != 'i' && arr.dtype().kind() != 'u')
    throw py::value_error("streams must hold integers");
  auto values = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>::ensure(arr);
  std::vector<std::uint64_t> out(static_cast<std::size_t>(n));
  for (py::ssize_t i = 0; i < n; ++i) {
    if (values.at(i) < 0) throw py::value_error("streams must be >= 0");
    out[i] = static_cast<std::uint64_t>(values.at(i));
  }
  return out;
}

void check_options(const kin::IkOptions& o) {
  auto positive = [](double v, const char* name) {
    if (!std::isfinite(v) || v <= 0.0) {
      throw py::value_error(std::string(name) + " must be finite and > 0, got " +
                            std::to_string(v));
    }
  };
  auto non_negative = [](double v, const char* name) {
    if (!std::isfinite(v) || v < 0.0) {
      throw py::value_error(std::string(name) + " must be finite and >= 0, got " +
                            std::to_string(v));
    }
  };
  positive(o.tol_pos_m, "tol_pos_m");
  positive(o.tol_rot_rad, "tol_rot_rad");
  positive(o.max_step_rad, "max_step_rad");
  positive(o.singular_manipulability, "singular_manipulability");
  non_negative(o.damping_bias, "damping_bias");
  non_negative(o.damping_error, "damping_error");
  non_negative(o.damping_singular, "damping_singular");
  if (o.damping_bias + o.damping_error == 0.0) {
    throw py::value_error(
        "damping_bias and damping_error cannot both be 0 (the step would be undamped)");
  }
  if (o.max_iters < 0)
    throw py::value_error("max_iters must be >= 0, got " + std::to_string(o.max_iters));
  if (o.restarts < 0)
    throw py::value_error("restarts must be >= 0, got " + std::to_string(o.restarts));
  if (o.stall_iters < 1)
    throw py::value_error("stall_iters must be >= 1, got " + std::to_string(o.stall_iters));
  if (o.threads < 0)
    throw py::value_error("threads must be >= 0 (0: all cores), got " + std::to_string(o.threads));
}

template <typename Derived>
py::array_t<double> to_numpy(const Eigen::DenseBase<Derived>& m, std::vector<py::ssize_t> shape) {
  py::array_t<double> out(shape);
  Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
      out.mutable_data(), m.rows(), m.cols()) = m.template cast<double>();
  return out;
}

template <typename Vec>
py::array_t<bool> bool_numpy(const Vec& v) {
  py::array_t<bool> out(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) out.mutable_data()[i] = v[i];
  return out;
}

template <typename Vec>
py::array_t<std::int64_t> int_numpy(const Vec& v) {
  py::array_t<std::int64_t> out(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) out.mutable_data()[i] = v[i];
  return out;
}

// FK, Jacobian, M, P and C of one batch.
struct Evaluation {
  py::object T_base_ee;
  py::object jacobian;
  py::array_t<double> manipulability;
  py::array_t<double> penalty;
  py::array_t<double> penalized;
};

Evaluation evaluate(const kin::ArmChain& chain, const py::object& Q_obj, double k, bool with_pose,
                    bool with_jacobian, int threads) {
  check_k(k);
  if (threads < 0) {
    throw py::value_error("threads must be >= 0 (0: all cores), got " + std::to_string(threads));
  }
  const Array Q = checked(Q_obj, "Q", {-1, kin::kDof});
  const py::ssize_t n = Q.shape(0);
  py::array_t<double> T({with_pose ? n : 0, py::ssize_t{4}, py::ssize_t{4}});
  py::array_t<double> J({with_jacobian ? n : 0, py::ssize_t{6}, py::ssize_t{kin::kDof}});
  py::array_t<double> M(n), P(n), C(n);
  {
    Eigen::Map<kin::PoseBatch> T_map(T.mutable_data(), T.shape(0), 16);
    Eigen::Map<kin::JacobianBatch> J_map(J.mutable_data(), J.shape(0), 6 * kin::kDof);
    Eigen::Map<Eigen::VectorXd> M_map(M.mutable_data(), n), P_map(P.mutable_data(), n),
        C_map(C.mutable_data(), n);
    py::gil_scoped_release release;
    chain.evaluate_batch(config_map(Q), k, T_map, J_map, M_map, P_map, C_map, threads);
  }
  return {with_pose ? py::object(T) : py::none(), with_jacobian ? py::object(J) : py::none(), M, P,
          C};
}

py::array_t<double> fk(const kin::ArmChain& chain, const py::object& Q_obj) {
  const Array Q = checked(Q_obj, "Q", {-1, kin::kDof});
  const py::ssize_t n = Q.shape(0);
  py::array_t<double> T({n, py::ssize_t{4}, py::ssize_t{4}});
  Eigen::Map<kin::PoseBatch> T_map(T.mutable_data(), n, 16);
  py::gil_scoped_release release;
  chain.fk_batch(config_map(Q), T_map);
  return T;
}

py::array_t<double> jacobian(const kin::ArmChain& chain, const py::object& Q_obj) {
  const Array Q = checked(Q_obj, "Q", {-1, kin::kDof});
  const py::ssize_t n = Q.shape(0);
  py::array_t<double> J({n, py::ssize_t{6}, py::ssize_t{kin::kDof}});
  Eigen::Map<kin::JacobianBatch> J_map(J.mutable_data(), n, 6 * kin::kDof);
  py::gil_scoped_release release;
  chain.jacobian_batch(config_map(Q), J_map);
  return J;
}

void check_tracking_options(const kin::TrackingOptions& o) {
  auto require = [](bool ok, const std::string& message) {
    if (!ok) throw py::value_error(message);
  };
  require(std::isfinite(o.task_gain) && o.task_gain > 0.0 && o.task_gain <= 1.0,
          "task_gain must be in (0, 1], got " + std::to_string(o.task_gain));
  require(std::isfinite(o.damping_threshold) && o.damping_threshold > 0.0,
          "damping_threshold must be finite and > 0, got " + std::to_string(o.damping_threshold));
  require(std::isfinite(o.damping_max) && o.damping_max >= 0.0,
          "damping_max must be finite and >= 0, got " + std::to_string(o.damping_max));
  require(std::isfinite(o.null_space_gain) && o.null_space_gain >= 0.0 && o.null_space_gain <= 1.0,
          "null_space_gain must be in [0, 1], got " + std::to_string(o.null_space_gain));
  require(std::isfinite(o.max_null_step_rad) && o.max_null_step_rad > 0.0,
          "max_null_step_rad must be finite and > 0, got " + std::to_string(o.max_null_step_rad));
  require(std::isfinite(o.step_error_clamp_m) && o.step_error_clamp_m > 0.0,
          "step_error_clamp_m must be finite and > 0, got " + std::to_string(o.step_error_clamp_m));
  require(
      std::isfinite(o.step_error_clamp_rad) && o.step_error_clamp_rad > 0.0,
      "step_error_clamp_rad must be finite and > 0, got " + std::to_string(o.step_error_clamp_rad));
  require(o.posture_weights.allFinite() && (o.posture_weights.array() >= 0.0).all(),
          "posture_weights must be 7 finite numbers >= 0");
}

// A configuration inside the limits, or within the slack of them (a measured state after a small
// overshoot, projected in by the step, as NullSpaceIK does).
kin::Config checked_config(const kin::ArmChain& c, const py::object& obj, const char* name,
                           double slack_rad) {
  const Array a = checked(obj, name, {kin::kDof});
  const kin::Config q = Eigen::Map<const kin::Config>(a.data());
  for (int j = 0; j < kin::kDof; ++j) {
    if (q[j] < c.lower()[j] - slack_rad || q[j] > c.upper()[j] + slack_rad) {
      throw py::value_error(std::string(name) + "[" + std::to_string(j) +
                            "] = " + std::to_string(q[j]) + " rad is outside its limits [" +
                            std::to_string(c.lower()[j]) + ", " + std::to_string(c.upper()[j]) +
                            "] by more than " + std::to_string(slack_rad) + " rad");
    }
  }
  return q;
}

kin::Config checked_bound(const py::object& obj) {
  const Array a = checked(obj, "bound", {kin::kDof});
  const kin::Config b = Eigen::Map<const kin::Config>(a.data());
  if (!(b.array() > 0.0).all()) throw py::value_error("bound must be 7 joint steps [rad] > 0");
  return b;
}

void check_tolerances(double tol_m, double tol_rad) {
  if (!(std::isfinite(tol_m) && tol_m > 0.0 && std::isfinite(tol_rad) && tol_rad > 0.0)) {
    throw py::value_error("tol_m and tol_rad must be finite and > 0, got " + std::to_string(tol_m) +
                          " and " + std::to_string(tol_rad));
  }
}

py::tuple track_result(const kin::TrackResult& r) {
  return py::make_tuple(to_numpy(r.q, {r.q.rows(), kin::kDof}), r.first_off, r.reached);
}

}  // namespace

void define_kinematics(py::module_& m) {
  py::class_<kin::TrackingOptions>(m, "_TrackingOptions",
                                   "Gains of the per-tick null-space IK (see cpp/tracking.h).")
      .def(py::init<>())
      .def_readwrite("task_gain", &kin::TrackingOptions::task_gain)
      .def_readwrite("damping_threshold", &kin::TrackingOptions::damping_threshold)
      .def_readwrite("damping_max", &kin::TrackingOptions::damping_max)
      .def_property(
          "posture_weights",
          [](const kin::TrackingOptions& o) { return to_numpy(o.posture_weights, {kin::kDof}); },
          [](kin::TrackingOptions& o, const py::object& w) {
            const Array a = checked(w, "posture_weights", {kin::kDof});
            o.posture_weights = Eigen::Map<const kin::Config>(a.data());
          })
      .def_readwrite("null_space_gain", &kin::TrackingOptions::null_space_gain)
      .def_readwrite("max_null_step_rad", &kin::TrackingOptions::max_null_step_rad)
      .def_readwrite("step_error_clamp_m", &kin::TrackingOptions::step_error_clamp_m)
      .def_readwrite("step_error_clamp_rad", &kin::TrackingOptions::step_error_clamp_rad)
      .def_readwrite("position_priority", &kin::TrackingOptions::position_priority)
      .def("__repr__", [](const kin::TrackingOptions& o) {
        std::ostringstream s;
        s << "_TrackingOptions(task_gain=" << o.task_gain
          << ", null_space_gain=" << o.null_space_gain
          << ", position_priority=" << (o.position_priority ? "True" : "False") << ")";
        return s.str();
      });

  py::class_<kin::IkOptions>(m, "_IkOptions",
                             "Damped-least-squares IK settings (see cpp/kinematics.h).")
      .def(py::init<>())
      .def_readwrite("tol_pos_m", &kin::IkOptions::tol_pos_m)
      .def_readwrite("tol_rot_rad", &kin::IkOptions::tol_rot_rad)
      .def_readwrite("max_iters", &kin::IkOptions::max_iters)
      .def_readwrite("restarts", &kin::IkOptions::restarts)
      .def_readwrite("seed", &kin::IkOptions::seed)
      .def_readwrite("damping_bias", &kin::IkOptions::damping_bias)
      .def_readwrite("damping_error", &kin::IkOptions::damping_error)
      .def_readwrite("damping_singular", &kin::IkOptions::damping_singular)
      .def_readwrite("singular_manipulability", &kin::IkOptions::singular_manipulability)
      .def_readwrite("max_step_rad", &kin::IkOptions::max_step_rad)
      .def_readwrite("stall_iters", &kin::IkOptions::stall_iters)
      .def_readwrite("threads", &kin::IkOptions::threads,
                     "OpenMP threads over a batch's targets (0: all cores)")
      .def("__repr__", [](const kin::IkOptions& o) {
        std::ostringstream s;
        s << "_IkOptions(tol_pos_m=" << o.tol_pos_m << ", tol_rot_rad=" << o.tol_rot_rad
          << ", max_iters=" << o.max_iters << ", restarts=" << o.restarts << ", seed=" << o.seed
          << ")";
        return s.str();
      });

  py::class_<kin::SearchOptions>(m, "_SearchOptions", "Penalized-manipulability search settings.")
      .def(py::init<>())
      .def_readwrite("ik", &kin::SearchOptions::ik)
      .def_readwrite("k", &kin::SearchOptions::k)
      .def_readwrite("use_penalty", &kin::SearchOptions::use_penalty)
      .def_readwrite("self_motion_samples", &kin::SearchOptions::self_motion_samples)
      .def_readwrite("refine_steps", &kin::SearchOptions::refine_steps)
      .def("__repr__", [](const kin::SearchOptions& o) {
        std::ostringstream s;
        s << "_SearchOptions(k=" << o.k << ", use_penalty=" << (o.use_penalty ? "True" : "False")
          << ", self_motion_samples=" << o.self_motion_samples << ")";
        return s.str();
      });

  py::class_<Evaluation>(m, "_Evaluation",
                         "FK, Jacobian, M (eq. 8), P (eq. 9) and C (eq. 10) of a batch.")
      .def_readonly("T_base_ee", &Evaluation::T_base_ee)
      .def_readonly("jacobian", &Evaluation::jacobian)
      .def_readonly("manipulability", &Evaluation::manipulability)
      .def_readonly("penalty", &Evaluation::penalty)
      .def_readonly("penalized", &Evaluation::penalized)
      .def("__repr__", [](const Evaluation& e) {
        return "_Evaluation(n=" + std::to_string(e.manipulability.size()) + ")";
      });

  py::class_<kin::IkBatchResult>(m, "_IkBatchResult", "Per-target IK results.")
      .def_property_readonly(
          "q", [](const kin::IkBatchResult& r) { return to_numpy(r.q, {r.q.rows(), kin::kDof}); })
      .def_property_readonly("success",
                             [](const kin::IkBatchResult& r) { return bool_numpy(r.success); })
      .def_property_readonly(
          "pos_err_m",
          [](const kin::IkBatchResult& r) { return to_numpy(r.pos_err_m, {r.pos_err_m.size()}); })
      .def_property_readonly("rot_err_rad",
                             [](const kin::IkBatchResult& r) {
                               return to_numpy(r.rot_err_rad, {r.rot_err_rad.size()});
                             })
      .def_property_readonly("iterations",
                             [](const kin::IkBatchResult& r) { return int_numpy(r.iterations); })
      .def_property_readonly("restarts",
                             [](const kin::IkBatchResult& r) { return int_numpy(r.restarts); })
      .def("__repr__", &kin::IkBatchResult::repr);

  py::class_<kin::SearchResult>(m, "_SearchResult", "Per-candidate search results and the ranking.")
      .def_property_readonly(
          "q", [](const kin::SearchResult& r) { return to_numpy(r.q, {r.q.rows(), kin::kDof}); })
      .def_property_readonly("reachable",
                             [](const kin::SearchResult& r) { return bool_numpy(r.reachable); })
      .def_property_readonly("manipulability",
                             [](const kin::SearchResult& r) {
                               return to_numpy(r.manipulability, {r.manipulability.size()});
                             })
      .def_property_readonly(
          "penalty",
          [](const kin::SearchResult& r) { return to_numpy(r.penalty, {r.penalty.size()}); })
      .def_property_readonly(
          "penalized",
          [](const kin::SearchResult& r) { return to_numpy(r.penalized, {r.penalized.size()}); })
      .def_property_readonly(
          "score", [](const kin::SearchResult& r) { return to_numpy(r.score, {r.score.size()}); })
      .def_property_readonly("order", [](const kin::SearchResult& r) { return int_numpy(r.order); })
      .def_property_readonly("best_index",
                             [](const kin::SearchResult& r) -> py::object {
                               return r.best_index < 0 ? py::object(py::none())
                                                       : py::object(py::int_(r.best_index));
                             })
      .def("__repr__", &kin::SearchResult::repr);

  py::class_<kin::ArmChain>(
      m, "_ArmChain",
      "Serial revolute chain of the arm built from ArmModel.chain_parameters (see "
      "sharedgrasp.kinematics.chain.ArmChain for the documented wrapper).")
      .def(py::init([](const py::object& placements, const py::object& axes,
                       const py::object& T_last_ee, const py::object& lower,
                       const py::object& upper) {
             return kin::ArmChain(make_parameters(placements, axes, T_last_ee, lower, upper));
           }),
           py::arg("joint_placements"), py::arg("axes"), py::arg("T_last_ee"), py::arg("lower"),
           py::arg("upper"))
      .def_property_readonly(
          "lower", [](const kin::ArmChain& c) { return to_numpy(c.lower(), {kin::kDof}); })
      .def_property_readonly(
          "upper", [](const kin::ArmChain& c) { return to_numpy(c.upper(), {kin::kDof}); })
      .def_property_readonly("reach_m", &kin::ArmChain::reach_m)
      .def_property_readonly("wrist_reach_m", &kin::ArmChain::wrist_reach_m)
      .def_property_readonly(
          "p_base_joint1", [](const kin::ArmChain& c) { return to_numpy(c.p_base_joint1(), {3}); })
      .def("fk", &fk, py::arg("Q"), "End-effector poses T_base_ee (N, 4, 4) of Q (N, 7) float64.")
      .def("jacobian", &jacobian, py::arg("Q"),
           "Geometric Jacobians (N, 6, 7), [linear; angular] in the base frame, of Q (N, 7).")
      .def(
          "evaluate",
          [](const kin::ArmChain& c, const py::object& Q, double k, bool with_pose,
             bool with_jacobian,
             int threads) { return evaluate(c, Q, k, with_pose, with_jacobian, threads); },
          py::arg("Q"), py::arg("k"), py::arg("with_pose") = true, py::arg("with_jacobian") = true,
          py::arg("threads") = 1,
          "FK (N, 4, 4), Jacobian (N, 6, 7), M, P and C (N,) of Q (N, 7) float64; batches of "
          "4096 rows or more over `threads` OpenMP threads (0: all cores).")
      .def(
          "track",
          [](const kin::ArmChain& c, const py::object& q0_obj, const py::object& T_obj,
             const py::object& theta_obj, const py::object& bound_obj,
             const kin::TrackingOptions& options, bool stop_when_off, double tol_m, double tol_rad,
             double slack_rad) {
            check_tracking_options(options);
            if (stop_when_off) check_tolerances(tol_m, tol_rad);
            const kin::Config q0 = checked_config(c, q0_obj, "q0", slack_rad);
            const kin::Config theta = checked_config(c, theta_obj, "theta_prefer", 0.0);
            const kin::Config bound = checked_bound(bound_obj);
            const Array T = checked(T_obj, "T_targets", {-1, 4, 4});
            check_rigid(T, "T_targets");
            kin::TrackResult r;
            {
              py::gil_scoped_release release;
              r = kin::track(c, q0, pose_map(T), theta, bound, options, stop_when_off, tol_m,
                             tol_rad);
            }
            return track_result(r);
          },
          py::arg("q0"), py::arg("T_targets"), py::arg("theta_prefer"), py::arg("bound"),
          py::arg("options"), py::arg("stop_when_off"), py::arg("tol_m"), py::arg("tol_rad"),
          py::arg("slack_rad"),
          "Per-tick null-space IK from q0 (7,) along T_targets (N, 4, 4): (Q (K, 7), first tick "
          "off its target or -1, False).")
      .def(
          "settle",
          [](const kin::ArmChain& c, const py::object& q0_obj, const py::object& T_obj,
             const py::object& theta_obj, const py::object& bound_obj,
             const kin::TrackingOptions& options, int max_ticks, double tol_m, double tol_rad,
             double slack_rad) {
            check_tracking_options(options);
            check_tolerances(tol_m, tol_rad);
            if (max_ticks < 0)
              throw py::value_error("max_ticks must be >= 0, got " + std::to_string(max_ticks));
            const kin::Config q0 = checked_config(c, q0_obj, "q0", slack_rad);
            const kin::Config theta = checked_config(c, theta_obj, "theta_prefer", 0.0);
            const kin::Config bound = checked_bound(bound_obj);
            const Array T = checked(T_obj, "T_target", {1, 4, 4});
            check_rigid(T, "T_target");
            const kin::Pose T_target = Eigen::Map<const kin::RowPose>(T.data());
            kin::TrackResult r;
            {
              py::gil_scoped_release release;
              r = kin::settle(c, q0, T_target, theta, bound, options, max_ticks, tol_m, tol_rad);
            }
            return track_result(r);
          },
          py::arg("q0"), py::arg("T_target"), py::arg("theta_prefer"), py::arg("bound"),
          py::arg("options"), py::arg("max_ticks"), py::arg("tol_m"), py::arg("tol_rad"),
          py::arg("slack_rad"),
          "Up to max_ticks per-tick IK steps towards T_target (1, 4, 4), stopping once within "
          "tolerance: (q (1, 7), -1, reached).")
      .def(
          "ik",
          [](const kin::ArmChain& c, const py::object& T_obj, const py::object& seeds_obj,
             const kin::IkOptions& options, const py::object& streams_obj) {
            check_options(options);
            const Array T = checked(T_obj, "T_targets", {-1, 4, 4});
            check_rigid(T, "T_targets");
            const Array S = checked(seeds_obj, "q_seed", {-1, kin::kDof});
            if (S.shape(0) != 1 && S.shape(0) != T.shape(0)) {
              throw py::value_error("q_seed must be (1, 7) or (" + std::to_string(T.shape(0)) +
                                    ", 7), got " + shape_text(S));
            }
            const std::vector<std::uint64_t> streams = checked_streams(streams_obj, T.shape(0));
            py::gil_scoped_release release;
            return c.ik_batch(pose_map(T), config_map(S), options,
                              streams.empty() ? nullptr : streams.data());
          },
          py::arg("T_targets"), py::arg("q_seed"), py::arg("options"),
          py::arg("streams") = py::none(),
          "Damped-least-squares IK for T_targets (N, 4, 4) from q_seed (N, 7) or (1, 7); "
          "streams (N,) int64 >= 0: each target's random stream (None: its index).")
      .def(
          "search",
          [](const kin::ArmChain& c, const py::object& T_obj, const py::object& seed_obj,
             const kin::SearchOptions& options) {
            check_options(options.ik);
            check_k(options.k);
            if (options.refine_steps < 0) {
              throw py::value_error("refine_steps must be >= 0, got " +
                                    std::to_string(options.refine_steps));
            }
            if (options.self_motion_samples < 0) {
              throw py::value_error("self_motion_samples must be >= 0, got " +
                                    std::to_string(options.self_motion_samples));
            }
            const Array T = checked(T_obj, "T_candidates", {-1, 4, 4});
            check_rigid(T, "T_candidates");
            const Array S = checked(seed_obj, "q_seed", {-1, kin::kDof});
            if (S.shape(0) != 1 && S.shape(0) != T.shape(0)) {
              throw py::value_error("q_seed must be (1, 7) or (" + std::to_string(T.shape(0)) +
                                    ", 7), got " + shape_text(S));
            }
            py::gil_scoped_release release;
            return c.search(pose_map(T), config_map(S), options);
          },
          py::arg("T_candidates"), py::arg("q_seed"), py::arg("options"),
          "IK, M, P and C for every candidate pose (N, 4, 4) from q_seed (N, 7) or (1, 7); ranked "
          "results.");
}

}  // namespace sharedgrasp::bindings
