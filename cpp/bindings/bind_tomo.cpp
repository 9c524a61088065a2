// pybind11 glue for the tomography kernels: the only place where tomo code meets Python.
// Inputs are validated by python/grainlab/tomo (shapes, dtypes, finiteness); here arrays are
// only required to be C-contiguous of the right dtype (noconvert: no silent copies or casts),
// and the GIL is released around every kernel.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <optional>
#include <string>
#include <vector>

#include "grainlab/tomo/block_jacobian.hpp"
#include "grainlab/tomo/grain_jacobian.hpp"
#include "grainlab/tomo/grain_projector.hpp"
#include "grainlab/tomo/projector.hpp"
#include "grainlab/tomo/ray_walk.hpp"

namespace py = pybind11;
using grainlab::index_t;
using namespace grainlab::tomo;

namespace {

template <class T>
using carray = py::array_t<T, py::array::c_style>;

Method parse_method(const std::string& name) {
  if (name == "jacobs") return Method::jacobs;
  if (name == "siddon") return Method::siddon;
  if (name == "naive") return Method::naive;
  if (name == "joseph") return Method::joseph;
  throw std::invalid_argument("unknown radiological-path method '" + name + "'");
}

Beam parse_beam(const std::string& name) {
  if (name == "integrated") return Beam::integrated;
  if (name == "mean") return Beam::mean;
  throw std::invalid_argument("unknown beam model '" + name + "' (integrated or mean)");
}

// Holds the arrays of a grainlab.tomo.VectorGeometry alive while a kernel reads them.
template <int D>
struct BoundGeometry {
  carray<double> src_or_dir, det_center, det_u, det_v;
  DetectorGeometry<D> view;

  explicit BoundGeometry(const py::object& vg) {
    view.cone = vg.attr("is_cone").template cast<bool>();
    src_or_dir = vg.attr(view.cone ? "source" : "ray_direction").template cast<carray<double>>();
    det_center = vg.attr("det_center").template cast<carray<double>>();
    det_u = vg.attr("det_u").template cast<carray<double>>();
    const auto shape = vg.attr("detector_shape").template cast<std::vector<index_t>>();
    view.n_angles = det_center.shape(0);
    if (det_center.ndim() != 2 || det_center.shape(1) != D)
      throw std::invalid_argument("geometry dimension does not match the volume dimension");
    if constexpr (D == 3) {
      det_v = vg.attr("det_v").template cast<carray<double>>();
      view.rows = shape.at(0);
      view.cols = shape.at(1);
      view.det_v = det_v.data();
    } else {
      view.rows = 1;
      view.cols = shape.at(0);
    }
    view.source_or_direction = src_or_dir.data();
    view.det_center = det_center.data();
    view.det_u = det_u.data();
  }
  std::vector<py::ssize_t> projection_shape() const {
    if constexpr (D == 3) return {view.n_angles, view.rows, view.cols};
    return {view.n_angles, view.cols};
  }
};

template <int D>
VoxelGrid<D> make_grid(const std::vector<index_t>& shape_zyx, const std::vector<double>& h_xyz,
                       const std::vector<double>& first_centre_xyz) {
  if (shape_zyx.size() != D || h_xyz.size() != D || first_centre_xyz.size() != D)
    throw std::invalid_argument("grid description has the wrong dimension");
  std::vector<index_t> n_xyz(shape_zyx.rbegin(), shape_zyx.rend());
  return VoxelGrid<D>::make(n_xyz.data(), h_xyz.data(), first_centre_xyz.data());
}

template <int D, class T>
py::tuple project_volume_d(const carray<T>& mu, const std::vector<double>& h, const std::vector<double>& first,
                           const py::object& geometry, const std::string& method, int subrays, const std::string& beam) {
  const std::vector<index_t> shape(mu.shape(), mu.shape() + mu.ndim());
  const VoxelGrid<D> grid = make_grid<D>(shape, h, first);
  BoundGeometry<D> geo(geometry);
  const Method m = parse_method(method);
  carray<T> out(geo.projection_shape());
  index_t hits;
  {
    py::gil_scoped_release release;
    hits = project_volume<D, T>(mu.data(), grid, geo.view, m, subrays, out.mutable_data(), parse_beam(beam));
  }
  return py::make_tuple(out, hits);
}

template <class T>
py::tuple project_volume_py(const carray<T>& mu, const std::vector<double>& h, const std::vector<double>& first,
                            const py::object& geometry, const std::string& method, int subrays,
                            const std::string& beam) {
  if (mu.ndim() == 3) return project_volume_d<3, T>(mu, h, first, geometry, method, subrays, beam);
  if (mu.ndim() == 2) return project_volume_d<2, T>(mu, h, first, geometry, method, subrays, beam);
  throw std::invalid_argument("volume must be 2D or 3D");
}

template <int D, class T>
carray<T> backproject_d(const carray<T>& sino, const std::vector<index_t>& shape, const std::vector<double>& h,
                        const std::vector<double>& first, const py::object& geometry, const std::string& method,
                        int subrays) {
  const VoxelGrid<D> grid = make_grid<D>(shape, h, first);
  BoundGeometry<D> geo(geometry);
  const Method m = parse_method(method);
  carray<T> out(std::vector<py::ssize_t>(shape.begin(), shape.end()));
  {
    py::gil_scoped_release release;
    backproject_volume<D, T>(sino.data(), grid, geo.view, m, out.mutable_data(), subrays);
  }
  return out;
}

template <class T>
carray<T> backproject_py(const carray<T>& sino, const std::vector<index_t>& shape, const std::vector<double>& h,
                         const std::vector<double>& first, const py::object& geometry, const std::string& method,
                         int subrays) {
  if (shape.size() == 3) return backproject_d<3, T>(sino, shape, h, first, geometry, method, subrays);
  if (shape.size() == 2) return backproject_d<2, T>(sino, shape, h, first, geometry, method, subrays);
  throw std::invalid_argument("volume must be 2D or 3D");
}

// Grain sets cross as flat arrays (see grainlab.ddpc.GrainSet._kernel_args).
template <int D, class T>
struct BoundGrains {
  GrainSetView<D, T> view;
  BoundGrains(const carray<T>& data, const carray<index_t>& offsets, const carray<index_t>& shapes_xyz,
              const carray<double>& first_centres, const carray<double>& centres, const std::vector<double>& h) {
    view.n_grains = shapes_xyz.shape(0);
    if (shapes_xyz.ndim() != 2 || shapes_xyz.shape(1) != D || offsets.shape(0) != view.n_grains + 1 ||
        first_centres.shape(0) != view.n_grains || centres.shape(0) != view.n_grains || h.size() != D)
      throw std::invalid_argument("inconsistent grain-set arrays");
    view.data = data.data();
    view.offsets = offsets.data();
    view.shapes = shapes_xyz.data();
    view.first_centres = first_centres.data();
    view.centres = centres.data();
    for (int c = 0; c < D; ++c) view.h(c) = h[c];
  }
};

carray<index_t> footprints_to_array(const std::vector<Footprint>& fp, index_t n_grains, index_t n_angles) {
  carray<index_t> out({n_grains, n_angles, index_t{4}});
  index_t* p = out.mutable_data();
  for (const Footprint& f : fp) {
    *p++ = f.row0;
    *p++ = f.row1;
    *p++ = f.col0;
    *p++ = f.col1;
  }
  return out;
}

template <int D, class T>
py::tuple project_grains_d(const carray<T>& data, const carray<index_t>& offsets, const carray<index_t>& shapes,
                           const carray<double>& first_centres, const carray<double>& centres,
                           const std::vector<double>& h, const carray<double>& q, const py::object& geometry,
                           const std::string& method, int subrays) {
  BoundGrains<D, T> gs(data, offsets, shapes, first_centres, centres, h);
  if (q.ndim() != 2 || q.shape(0) != gs.view.n_grains || q.shape(1) != kGrainDofs<D>)
    throw std::invalid_argument("q has the wrong shape");
  BoundGeometry<D> geo(geometry);
  const Method m = parse_method(method);
  carray<T> out(geo.projection_shape());
  std::vector<Footprint> fp;
  {
    py::gil_scoped_release release;
    project_grains<D, T>(gs.view, q.data(), geo.view, m, subrays, out.mutable_data(), &fp);
  }
  return py::make_tuple(out, footprints_to_array(fp, gs.view.n_grains, geo.view.n_angles));
}

template <class T>
py::tuple project_grains_py(const carray<T>& data, const carray<index_t>& offsets, const carray<index_t>& shapes,
                            const carray<double>& first_centres, const carray<double>& centres,
                            const std::vector<double>& h, const carray<double>& q, const py::object& geometry,
                            const std::string& method, int subrays) {
  if (shapes.ndim() == 2 && shapes.shape(1) == 3)
    return project_grains_d<3, T>(data, offsets, shapes, first_centres, centres, h, q, geometry, method, subrays);
  if (shapes.ndim() == 2 && shapes.shape(1) == 2)
    return project_grains_d<2, T>(data, offsets, shapes, first_centres, centres, h, q, geometry, method, subrays);
  throw std::invalid_argument("grain shapes must be (n, 2) or (n, 3)");
}

template <int D, class T>
py::tuple grain_jacobian_d(const carray<T>& data, const carray<index_t>& offsets, const carray<index_t>& shapes,
                           const carray<double>& first_centres, const carray<double>& centres,
                           const std::vector<double>& h, const carray<double>& q, const py::object& geometry,
                           int subrays, const std::optional<carray<double>>& secant_steps,
                           const std::string& method) {
  BoundGrains<D, T> gs(data, offsets, shapes, first_centres, centres, h);
  if (q.ndim() != 2 || q.shape(0) != gs.view.n_grains || q.shape(1) != kGrainDofs<D>)
    throw std::invalid_argument("q has the wrong shape");
  if (secant_steps && (secant_steps->ndim() != 1 || secant_steps->shape(0) != gs.view.n_grains))
    throw std::invalid_argument("secant_steps must hold one step per grain");
  const double* steps = secant_steps ? secant_steps->data() : nullptr;
  const Method m = parse_method(method);
  BoundGeometry<D> geo(geometry);
  std::vector<Footprint> fp;
  std::vector<index_t> block_offsets;
  std::vector<double> values;
  {
    py::gil_scoped_release release;
    grain_jacobian<D, T>(gs.view, q.data(), geo.view, subrays, steps, fp, block_offsets, values, m);
  }
  carray<index_t> off(std::vector<py::ssize_t>{static_cast<py::ssize_t>(block_offsets.size())});
  std::copy(block_offsets.begin(), block_offsets.end(), off.mutable_data());
  // the values can be GiB on large packs: hand the buffer to NumPy instead of copying it
  auto* owned = new std::vector<double>(std::move(values));
  py::capsule release_values(owned, [](void* p) { delete static_cast<std::vector<double>*>(p); });
  carray<double> val(std::vector<py::ssize_t>{static_cast<py::ssize_t>(owned->size())}, owned->data(), release_values);
  return py::make_tuple(footprints_to_array(fp, gs.view.n_grains, geo.view.n_angles), off, val);
}

template <class T>
py::tuple grain_jacobian_py(const carray<T>& data, const carray<index_t>& offsets, const carray<index_t>& shapes,
                            const carray<double>& first_centres, const carray<double>& centres,
                            const std::vector<double>& h, const carray<double>& q, const py::object& geometry,
                            int subrays, const std::optional<carray<double>>& secant_steps,
                            const std::string& method) {
  if (shapes.ndim() == 2 && shapes.shape(1) == 3)
    return grain_jacobian_d<3, T>(data, offsets, shapes, first_centres, centres, h, q, geometry, subrays, secant_steps,
                                  method);
  if (shapes.ndim() == 2 && shapes.shape(1) == 2)
    return grain_jacobian_d<2, T>(data, offsets, shapes, first_centres, centres, h, q, geometry, subrays, secant_steps,
                                  method);
  throw std::invalid_argument("grain shapes must be (n, 2) or (n, 3)");
}

template <int D>
carray<index_t> footprints_d(const carray<index_t>& shapes, const carray<double>& first_centres,
                             const carray<double>& centres, const std::vector<double>& h, const carray<double>& q,
                             const py::object& geometry, const std::string& method) {
  const index_t n = shapes.shape(0);
  carray<index_t> offsets(std::vector<py::ssize_t>{n + 1});
  std::fill(offsets.mutable_data(), offsets.mutable_data() + n + 1, 0);
  carray<double> no_data(std::vector<py::ssize_t>{0});
  BoundGrains<D, double> gs(no_data, offsets, shapes, first_centres, centres, h);
  if (q.ndim() != 2 || q.shape(0) != n || q.shape(1) != kGrainDofs<D>) throw std::invalid_argument("q has the wrong shape");
  BoundGeometry<D> geo(geometry);
  const Method m = parse_method(method);
  std::vector<Footprint> fp;
  {
    py::gil_scoped_release release;
    fp = grain_footprints<D, double>(gs.view, grain_motions(gs.view, q.data()), geo.view, m);
  }
  return footprints_to_array(fp, n, geo.view.n_angles);
}

carray<index_t> footprints_py(const carray<index_t>& shapes, const carray<double>& first_centres,
                              const carray<double>& centres, const std::vector<double>& h, const carray<double>& q,
                              const py::object& geometry, const std::string& method) {
  if (shapes.ndim() == 2 && shapes.shape(1) == 3)
    return footprints_d<3>(shapes, first_centres, centres, h, q, geometry, method);
  if (shapes.ndim() == 2 && shapes.shape(1) == 2)
    return footprints_d<2>(shapes, first_centres, centres, h, q, geometry, method);
  throw std::invalid_argument("grain shapes must be (n, 2) or (n, 3)");
}

py::tuple chord_2d_py(const carray<double>& r, const carray<double>& alpha, double l) {
  if (r.size() != alpha.size()) throw std::invalid_argument("r and alpha must have the same size");
  std::vector<py::ssize_t> shape(r.shape(), r.shape() + r.ndim());
  carray<double> c(shape), dr(shape), da(shape);
  for (py::ssize_t k = 0; k < r.size(); ++k) {
    const Chord ch = chord_2d(r.data()[k], alpha.data()[k], l);
    c.mutable_data()[k] = ch.value;
    dr.mutable_data()[k] = ch.d_r;
    da.mutable_data()[k] = ch.d_alpha;
  }
  return py::make_tuple(c, dr, da);
}

template <class T>
void def_typed(py::module_& m) {
  m.def("project_volume", &project_volume_py<T>, py::arg("mu").noconvert(), py::arg("voxel_size"),
        py::arg("first_centre"), py::arg("geometry"), py::arg("method"), py::arg("subrays"),
        py::arg("beam") = "integrated",
        "Forward projection of a volume; returns (projections, number of rays meeting the volume).");
  m.def("backproject_volume", &backproject_py<T>, py::arg("sino").noconvert(), py::arg("shape"),
        py::arg("voxel_size"), py::arg("first_centre"), py::arg("geometry"), py::arg("method"),
        py::arg("subrays") = 1, "Exact adjoint of the linear project_volume (lumped beam, or beam='mean').");
  m.def("project_grains", &project_grains_py<T>, py::arg("data").noconvert(), py::arg("offsets"),
        py::arg("shapes"), py::arg("first_centres"), py::arg("centres"), py::arg("voxel_size"), py::arg("q"),
        py::arg("geometry"), py::arg("method"), py::arg("subrays"),
        "Per-grain Lagrangian projection; returns (projections, footprints).");
  m.def("grain_jacobian", &grain_jacobian_py<T>, py::arg("data").noconvert(), py::arg("offsets"),
        py::arg("shapes"), py::arg("first_centres"), py::arg("centres"), py::arg("voxel_size"), py::arg("q"),
        py::arg("geometry"), py::arg("subrays"), py::arg("secant_steps") = py::none(),
        py::arg("method") = "jacobs",
        "dP/dq per grain on its footprint, analytic or (secant_steps given) pixel-level central differences, "
        "of the chord model or (method 'joseph') of Joseph's interpolating model; "
        "returns (footprints, block offsets, values).");
}

// Keeps the arrays of a Jacobian alive while the C++ object borrows them.
class PyBlockJacobian {
 public:
  PyBlockJacobian(carray<index_t> footprints, carray<index_t> offsets, carray<double> values,
                  std::vector<index_t> projection_shape, int dofs)
      : fp_(std::move(footprints)), off_(std::move(offsets)), val_(std::move(values)),
        shape_(std::move(projection_shape)), jac_(make(fp_, off_, val_, shape_, dofs)) {}

  carray<double> apply(const carray<double>& v) const {
    if (v.ndim() != 1 || v.shape(0) != jac_.n_columns()) throw std::invalid_argument("v must have n_grains * dofs entries");
    carray<double> out(std::vector<py::ssize_t>(shape_.begin(), shape_.end()));
    py::gil_scoped_release release;
    jac_.apply(v.data(), out.mutable_data());
    return out;
  }
  carray<double> apply_transpose(const carray<double>& r) const {
    if (r.size() != jac_.n_pixels()) throw std::invalid_argument("r must have one entry per detector pixel");
    carray<double> out(std::vector<py::ssize_t>{static_cast<py::ssize_t>(jac_.n_columns())});
    py::gil_scoped_release release;
    jac_.apply_transpose(r.data(), out.mutable_data());
    return out;
  }
  carray<double> footprint_sums(const carray<double>& x) const {
    if (x.size() != jac_.n_pixels()) throw std::invalid_argument("x must have one entry per detector pixel");
    carray<double> out(std::vector<py::ssize_t>{fp_.shape(0)});
    py::gil_scoped_release release;
    jac_.footprint_sums(x.data(), out.mutable_data());
    return out;
  }
  carray<double> gram_blocks() const {
    const py::ssize_t n = fp_.shape(0), d = jac_.dofs();
    carray<double> out(std::vector<py::ssize_t>{n, d, d});
    py::gil_scoped_release release;
    jac_.gram_blocks(out.mutable_data());
    return out;
  }

 private:
  static BlockJacobian make(const carray<index_t>& fp, const carray<index_t>& off, const carray<double>& val,
                            const std::vector<index_t>& shape, int dofs) {
    if (fp.ndim() != 3 || fp.shape(2) != 4) throw std::invalid_argument("footprints must be (n_grains, n_angles, 4)");
    if (off.ndim() != 1 || off.shape(0) != fp.shape(0) + 1) throw std::invalid_argument("offsets must have n_grains + 1 entries");
    if (val.ndim() != 1 || val.shape(0) != off.data()[fp.shape(0)]) throw std::invalid_argument("values do not match the offsets");
    if (shape.size() != 2 && shape.size() != 3) throw std::invalid_argument("projection shape must be (angles, cols) or (angles, rows, cols)");
    const index_t rows = shape.size() == 3 ? shape[1] : 1, cols = shape.back();
    if (shape[0] != fp.shape(1)) throw std::invalid_argument("footprints and projection shape disagree on the angles");
    return BlockJacobian(fp.shape(0), fp.shape(1), rows, cols, dofs, fp.data(), off.data(), val.data());
  }
  carray<index_t> fp_, off_;
  carray<double> val_;
  std::vector<index_t> shape_;
  BlockJacobian jac_;
};

}  // namespace

void bind_tomo(py::module_& m) {
  def_typed<float>(m);
  def_typed<double>(m);
  m.def("grain_footprints", &footprints_py, py::arg("shapes"), py::arg("first_centres"), py::arg("centres"),
        py::arg("voxel_size"), py::arg("q"), py::arg("geometry"), py::arg("method") = "jacobs",
        "Pixel rectangles [row0, row1, col0, col1) of each moved grain, shape (n_grains, n_angles, 4).");
  py::class_<PyBlockJacobian>(m, "BlockJacobian",
                              "Products with a grain Jacobian in the layout grain_jacobian returns.")
      .def(py::init<carray<index_t>, carray<index_t>, carray<double>, std::vector<index_t>, int>(),
           py::arg("footprints"), py::arg("offsets"), py::arg("values").noconvert(), py::arg("projection_shape"),
           py::arg("dofs"))
      .def("apply", &PyBlockJacobian::apply, py::arg("v").noconvert(), "J v, shaped like the projections.")
      .def("apply_transpose", &PyBlockJacobian::apply_transpose, py::arg("r").noconvert(), "J^T r (flat).")
      .def("footprint_sums", &PyBlockJacobian::footprint_sums, py::arg("x").noconvert(),
           "Per-grain sums of a pixel vector over the footprints.")
      .def("gram_blocks", &PyBlockJacobian::gram_blocks, "Per-grain J_g^T J_g, (n, dofs, dofs).");
  m.def("chord_2d", &chord_2d_py, py::arg("r"), py::arg("alpha"), py::arg("l"),
        "Naive chord C(r, alpha) of a square voxel (2.19) and its derivatives (dC/dr, dC/dalpha).");
}
