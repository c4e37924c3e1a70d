// Bindings of the hand evaluation kernel (cpp/hands.h).
#include "hands.h"

#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <sstream>
#include <string>
#include <vector>

#include "bindings/areas.h"
#include "bindings/arrays.h"

namespace py = pybind11;

namespace sharedgrasp::bindings {

namespace {

struct PyHandSearch {
  py::array_t<double> position, width, score;
  py::array_t<int> reason;
};

// (S, O, 3, 3) float64, finite, S = rows.
py::array_t<double, py::array::c_style> checked_rotations(const py::handle& obj, py::ssize_t rows) {
  if (!py::isinstance<py::array>(obj))
    throw py::value_error("rotations must be a numpy array of shape (S, O, 3, 3) float64");
  auto arr = py::reinterpret_borrow<py::array>(obj);
  if (arr.ndim() != 4 || arr.shape(0) != rows || arr.shape(1) < 1 || arr.shape(2) != 3 ||
      arr.shape(3) != 3)
    throw py::value_error("rotations must be (S, O, 3, 3) with S = " + std::to_string(rows) +
                          " origins and O >= 1, got " + shape_str(arr));
  if (!arr.dtype().is(py::dtype::of<double>()))
    throw py::value_error("rotations must be float64, got " + dtype_str(arr));
  auto out = py::array_t<double, py::array::c_style>::ensure(arr);
  for (py::ssize_t i = 0; i < out.size(); ++i)
    if (!std::isfinite(out.data()[i])) throw py::value_error("rotations must be finite");
  return out;
}

py::array_t<std::uint8_t, py::array::c_style> checked_mask(const py::handle& obj,
                                                           py::ssize_t rows) {
  if (!py::isinstance<py::array>(obj))
    throw py::value_error("observed must be a numpy bool array of shape (N,)");
  auto arr = py::reinterpret_borrow<py::array>(obj);
  if (arr.ndim() != 1 || arr.shape(0) != rows)
    throw py::value_error("observed must be (" + std::to_string(rows) + ",), got " +
                          shape_str(arr));
  if (!arr.dtype().is(py::dtype::of<bool>()))
    throw py::value_error("observed must be bool, got " + dtype_str(arr));
  return py::array_t<std::uint8_t, py::array::c_style>::ensure(arr.view("uint8"));
}

hands::AlignedBox checked_box(const py::handle& lower, const py::handle& upper) {
  hands::AlignedBox b{checked_vector3(lower, "table_lower"), checked_vector3(upper, "table_upper")};
  if (!(b.lower.array() < b.upper.array()).all())
    throw py::value_error("table_lower must be below table_upper on every axis");
  return b;
}

void define_options(py::module_& m) {
  using O = hands::HandSearchOptions;
  py::class_<O>(m, "_HandSearchOptions", "Hand geometry (grasp frame) and search thresholds [m].")
      .def(py::init<>())
      .def_readwrite("palm_back_x_m", &O::palm_back_x_m)
      .def_readwrite("palm_front_x_m", &O::palm_front_x_m)
      .def_readwrite("palm_half_y_m", &O::palm_half_y_m)
      .def_readwrite("palm_half_z_m", &O::palm_half_z_m)
      .def_readwrite("finger_x0_m", &O::finger_x0_m)
      .def_readwrite("finger_x1_m", &O::finger_x1_m)
      .def_readwrite("finger_half_z_m", &O::finger_half_z_m)
      .def_readwrite("finger_thickness_m", &O::finger_thickness_m)
      .def_readwrite("max_opening_m", &O::max_opening_m)
      .def_readwrite("clearance_m", &O::clearance_m)
      .def_readwrite("touch_tolerance_m", &O::touch_tolerance_m)
      .def_readwrite("extremal_m", &O::extremal_m)
      .def_readwrite("friction_cone_deg", &O::friction_cone_deg)
      .def_readwrite("min_viable", &O::min_viable)
      .def_readwrite("min_closing_points", &O::min_closing_points)
      .def_readwrite("octree_resolution_m", &O::octree_resolution_m)
      .def_readwrite("threads", &O::threads, "OpenMP threads over the samples; 0: all cores")
      .def("validate", [](const O& o) {
        try {
          o.validate();
        } catch (const std::invalid_argument& e) {
          throw py::value_error(e.what());
        }
      });
}

// (B, 3) box centres and half extents -> boxes; halves finite and > 0.
std::vector<hands::GraspFrameBox> checked_boxes(const py::handle& centers,
                                                const py::handle& halves) {
  auto c = checked_matrix(centers, "box_centers", -1, 3);
  auto h = checked_matrix(halves, "box_halves", c.shape(0), 3);
  std::vector<hands::GraspFrameBox> boxes(static_cast<std::size_t>(c.shape(0)));
  for (py::ssize_t i = 0; i < c.shape(0); ++i) {
    boxes[i].center = {c.at(i, 0), c.at(i, 1), c.at(i, 2)};
    boxes[i].half = {h.at(i, 0), h.at(i, 1), h.at(i, 2)};
    if (!(boxes[i].half.array() > 0.0).all())
      throw py::value_error("box_halves must be > 0, got row " + std::to_string(i));
  }
  return boxes;
}

// (K, 4, 4) float64, finite.
py::array_t<double, py::array::c_style> checked_poses(const py::handle& obj) {
  if (!py::isinstance<py::array>(obj))
    throw py::value_error("poses must be a numpy array of shape (K, 4, 4) float64");
  auto arr = py::reinterpret_borrow<py::array>(obj);
  if (arr.ndim() != 3 || arr.shape(1) != 4 || arr.shape(2) != 4)
    throw py::value_error("poses must be (K, 4, 4), got " + shape_str(arr));
  if (!arr.dtype().is(py::dtype::of<double>()))
    throw py::value_error("poses must be float64, got " + dtype_str(arr));
  auto out = py::array_t<double, py::array::c_style>::ensure(arr);
  for (py::ssize_t i = 0; i < out.size(); ++i)
    if (!std::isfinite(out.data()[i]))
      throw py::value_error("poses must be finite, got a non-finite value in pose " +
                            std::to_string(i / 16));
  return out;
}

}  // namespace

void define_hands(py::module_& m) {
  define_options(m);
  py::list names;
  for (const char* n : hands::kReasonNames) names.append(n);
  m.attr("HAND_REASONS") = py::tuple(names);

  py::class_<PyHandSearch>(m, "_HandSearchResult")
      .def_readonly("position", &PyHandSearch::position, "(H, 3) grasp frame origins [m]")
      .def_readonly("width", &PyHandSearch::width, "(H,) object extent across the jaws [m]")
      .def_readonly("score", &PyHandSearch::score, "(H,) antipodal fraction")
      .def_readonly("reason", &PyHandSearch::reason,
                    "(H,) -1 kept, else an index into HAND_REASONS")
      .def("__repr__", [](const PyHandSearch& r) {
        std::ostringstream s;
        s << "_HandSearchResult(hands=" << r.reason.shape(0) << ")";
        return s.str();
      });

  m.def(
      "_search_hands",
      [](py::object points, py::object observed, py::object normals, py::object origins,
         py::object rotations, py::object table_lower, py::object table_upper,
         const hands::HandSearchOptions& options) {
        try {
          options.validate();
        } catch (const std::invalid_argument& e) {
          throw py::value_error(e.what());
        }
        auto p = checked_matrix(points, "points", -1, 3);
        auto n = checked_matrix(normals, "normals", p.shape(0), 3);
        auto mask = checked_mask(observed, p.shape(0));
        auto o = checked_matrix(origins, "origins", -1, 3);
        auto R = checked_rotations(rotations, o.shape(0));
        const bool has_table = !table_lower.is_none() || !table_upper.is_none();
        const hands::AlignedBox table =
            has_table ? checked_box(table_lower, table_upper) : hands::AlignedBox{};
        const int orientations = static_cast<int>(R.shape(1));
        hands::HandSearchResult r;
        {
          py::gil_scoped_release release;
          r = hands::search_hands(as_points(p), mask.data(), as_points(n), as_points(o), R.data(),
                                  orientations, has_table ? &table : nullptr, options);
        }
        const auto H = static_cast<py::ssize_t>(r.reason.size());
        PyHandSearch out;
        out.position = to_numpy(r.position);
        out.width = py::array_t<double>(H, r.width.data());
        out.score = py::array_t<double>(H, r.score.data());
        out.reason = py::array_t<int>(H, r.reason.data());
        return out;
      },
      py::arg("points"), py::arg("observed"), py::arg("normals"), py::arg("origins"),
      py::arg("rotations"), py::arg("table_lower"), py::arg("table_upper"), py::arg("options"),
      R"doc(GPD's hand evaluation for every sample and orientation, with the exact collision checks.

Parameters
----------
points : (N, 3) float64 [m], observed and modelled-unseen points
observed : (N,) bool, True for observed points (contact evidence)
normals : (N, 3) float64, unit normals (rows of unobserved points are not read)
origins : (S, 3) float64 [m], the sample points
rotations : (S, O, 3, 3) float64, hand axes as columns (approach, closing, binormal)
table_lower, table_upper : (3,) [m] corners of the table box, or None for no table
options : _HandSearchOptions

Returns
-------
_HandSearchResult with position (H, 3), width (H,), score (H,), reason (H,), H = S * O.)doc");

  m.def(
      "_hand_cell_verdicts",
      [](py::object points, py::object poses, py::object box_centers, py::object box_halves,
         double cell_m, double margin_m, int threads) {
        auto p = checked_matrix(points, "points", -1, 3);
        auto T = checked_poses(poses);
        const std::vector<hands::GraspFrameBox> boxes = checked_boxes(box_centers, box_halves);
        if (!(std::isfinite(cell_m) && cell_m > 0.0))
          throw py::value_error("cell_m must be finite and > 0, got " + std::to_string(cell_m));
        if (!(std::isfinite(margin_m) && margin_m >= 0.0))
          throw py::value_error("margin_m must be finite and >= 0, got " +
                                std::to_string(margin_m));
        if (threads < 0)
          throw py::value_error("threads must be >= 0 (0: all cores), got " +
                                std::to_string(threads));
        std::vector<hands::CellVerdict> v;
        {
          py::gil_scoped_release release;
          v = hands::hand_cell_verdicts(as_points(p), T.data(), T.shape(0), boxes, cell_m, margin_m,
                                        threads);
        }
        py::array_t<std::int8_t> out(static_cast<py::ssize_t>(v.size()));
        for (std::size_t k = 0; k < v.size(); ++k)
          out.mutable_data()[k] = static_cast<std::int8_t>(v[k]);
        return out;
      },
      py::arg("points"), py::arg("poses"), py::arg("box_centers"), py::arg("box_halves"),
      py::arg("cell_m"), py::arg("margin_m"), py::arg("threads") = 0,
      R"doc(The open hand at each pose against the occupied cells of a cloud (coal's octree leaves).

Parameters
----------
points : (N, 3) float64 [m], the cloud
poses : (K, 4, 4) float64, T_base_grasp of each hand
box_centers, box_halves : (B, 3) float64 [m], the hand's boxes in the grasp frame
cell_m : cell side [m] (the octree resolution)
margin_m : band about touching left undecided [m]
threads : OpenMP threads over the poses (0: all cores)

Returns
-------
(K,) int8: 1 a box surely overlaps a cell, 0 every box surely clear, -1 undecided.)doc");
}

}  // namespace sharedgrasp::bindings
