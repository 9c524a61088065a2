// pybind11 glue for the DEM core: the only place where dem code meets Python.
// python/grainlab/dem validates everything (shapes, finiteness, overlaps, time step) and owns
// the configuration; here arrays are copied into the C++ state, and the GIL is released
// around the time loop.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <stdexcept>
#include <string>
#include <vector>

#include "grainlab/dem/stiffness.hpp"
#include "grainlab/dem/system.hpp"

namespace py = pybind11;
using grainlab::index_t;
using namespace grainlab::dem;

namespace {

template <class T>
using carray = py::array_t<T, py::array::c_style | py::array::forcecast>;

std::vector<Vec3> to_vec3(const carray<double>& a, index_t n, const char* name) {
  if (a.ndim() != 2 || a.shape(0) != n || a.shape(1) != 3)
    throw std::invalid_argument(std::string(name) + " must have shape (" + std::to_string(n) + ", 3)");
  std::vector<Vec3> out(n);
  const double* p = a.data();
  for (index_t i = 0; i < n; ++i) out[i] = Vec3(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
  return out;
}

std::vector<double> to_vector(const carray<double>& a, index_t n, const char* name) {
  if (a.ndim() != 1 || a.shape(0) != n)
    throw std::invalid_argument(std::string(name) + " must have shape (" + std::to_string(n) + ",)");
  return std::vector<double>(a.data(), a.data() + n);
}

Vec3 to_vec3(const carray<double>& a, const char* name) {
  if (a.size() != 3) throw std::invalid_argument(std::string(name) + " must have 3 components");
  return Vec3(a.data()[0], a.data()[1], a.data()[2]);
}

py::array_t<double> from_vec3(const std::vector<Vec3>& v) {
  py::array_t<double> out({static_cast<py::ssize_t>(v.size()), py::ssize_t{3}});
  double* p = out.mutable_data();
  for (size_t i = 0; i < v.size(); ++i)
    for (int a = 0; a < 3; ++a) p[3 * i + a] = v[i](a);
  return out;
}

py::array_t<double> from_vec3(const Vec3& v) {
  py::array_t<double> out(3);
  for (int a = 0; a < 3; ++a) out.mutable_data()[a] = v(a);
  return out;
}

py::array_t<double> from_mat3(const Mat3& m) {
  py::array_t<double> out({3, 3});
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) out.mutable_data()[3 * a + b] = m(a, b);
  return out;
}

Mat3 to_mat3(const carray<double>& a, const char* name) {
  if (a.size() != 9) throw std::invalid_argument(std::string(name) + " must be 3x3");
  Mat3 m;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m(r, c) = a.data()[3 * r + c];
  return m;
}

using HMSystem = System<HertzMindlin>;

template <class T>
py::array_t<T> to_numpy(std::vector<T>&& v) {
  auto* heap = new std::vector<T>(std::move(v));
  py::capsule owner(heap, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>({static_cast<py::ssize_t>(heap->size())}, {sizeof(T)}, heap->data(), owner);
}

// Arrays of the listed pairs, optionally only those in contact.
py::dict pair_arrays(const HMSystem& sys, bool contacts_only) {
  std::vector<index_t> keep;
  for (index_t p = 0; p < sys.list.size(); ++p)
    if (!contacts_only || sys.history[p].kt > 0.0) keep.push_back(p);
  const auto m = static_cast<py::ssize_t>(keep.size());
  py::array_t<std::int64_t> i({m}), j({m});
  py::array_t<double> tangential({m, py::ssize_t{3}}), normal({m, py::ssize_t{3}}), kt({m});
  py::array_t<double> force({m, py::ssize_t{3}}), branch({m, py::ssize_t{3}}), normal_force({m});
  py::array_t<bool> sliding({m});
  for (py::ssize_t q = 0; q < m; ++q) {
    const index_t p = keep[q];
    i.mutable_data()[q] = sys.list.first[p];
    j.mutable_data()[q] = sys.list.second[p];
    const PairHistory& h = sys.history[p];
    const bool have_force = p < static_cast<index_t>(sys.touching.size()) && sys.touching[p];
    const Vec3 f_ij = have_force ? sys.pair_force[p] : Vec3::Zero();
    const Vec3 r = sys.cell.branch(sys.s[sys.list.first[p]], sys.s[sys.list.second[p]]);
    // The normal of the last evaluation, for a pair in contact: the current one (the state is
    // read after a force evaluation at these positions), as the contact loop computes it.
    const Vec3 n_last = h.kt > 0.0 ? Vec3(r * (1.0 / r.norm())) : Vec3::Zero();
    for (int a = 0; a < 3; ++a) {
      tangential.mutable_data()[3 * q + a] = h.tangential(a);
      normal.mutable_data()[3 * q + a] = n_last(a);
      force.mutable_data()[3 * q + a] = f_ij(a);
      branch.mutable_data()[3 * q + a] = r(a);
    }
    kt.mutable_data()[q] = h.kt;
    normal_force.mutable_data()[q] = have_force ? sys.pair_normal_force[p] : 0.0;
    sliding.mutable_data()[q] = have_force && sys.sliding[p];
  }
  py::dict d;
  d["i"] = i;
  d["j"] = j;
  d["tangential_force"] = tangential;
  d["history_normal"] = normal;
  d["tangential_stiffness"] = kt;
  d["force"] = force;
  d["branch"] = branch;
  d["normal_force"] = normal_force;
  d["sliding"] = sliding;
  return d;
}

}  // namespace

void bind_dem(py::module_& m) {
  m.def(
      "assemble_stiffness",
      [](index_t n_grains, const carray<std::int64_t>& first, const carray<std::int64_t>& second,
         const carray<double>& normal, const carray<double>& branch, const carray<double>& lever_first,
         const carray<double>& lever_second, const carray<double>& kn, const carray<double>& kt,
         const carray<double>& geometric) {
        const index_t nc = first.size();
        if (second.size() != nc) throw std::invalid_argument("first and second must have the same length");
        StiffnessNetwork net;
        net.n_grains = n_grains;
        net.first.assign(first.data(), first.data() + nc);
        net.second.assign(second.data(), second.data() + nc);
        net.normal = to_vec3(normal, nc, "normal");
        net.branch = to_vec3(branch, nc, "branch");
        net.lever_first = to_vector(lever_first, nc, "lever_first");
        net.lever_second = to_vector(lever_second, nc, "lever_second");
        net.kn = to_vector(kn, nc, "kn");
        net.kt = to_vector(kt, nc, "kt");
        net.geometric = to_vector(geometric, nc, "geometric");
        CsrMatrix csr;
        {
          py::gil_scoped_release release;
          csr = assemble_stiffness(net);
        }
        return py::make_tuple(to_numpy(std::move(csr.indptr)), to_numpy(std::move(csr.indices)),
                              to_numpy(std::move(csr.data)));
      },
      py::arg("n_grains"), py::arg("first"), py::arg("second"), py::arg("normal"), py::arg("branch"),
      py::arg("lever_first"), py::arg("lever_second"), py::arg("kn"), py::arg("kt"), py::arg("geometric"),
      "Stiffness matrix K = G^T Kc G (thesis A.6) of a contact network as CSR arrays "
      "(indptr, indices, data), dimension 6 n + 6; see grainlab/dem/stiffness.hpp.");

  py::enum_<AxisControl>(m, "AxisControl")
      .value("fixed", AxisControl::fixed)
      .value("strain_rate", AxisControl::strain_rate)
      .value("stress", AxisControl::stress);

  py::class_<HMSystem>(m, "HertzMindlinSystem",
                       "Spheres in a periodic cell with the Hertz-Mindlin contact law (thesis sec. 4.2). "
                       "Positions are reduced coordinates in [0, 1)^3; velocities are the fluctuating part.")
      .def(py::init([](const carray<double>& s, const carray<double>& radius, const carray<double>& mass,
                       const carray<double>& inertia, const carray<double>& length, double skin) {
             auto sys = std::make_unique<HMSystem>();
             const index_t n = radius.size();
             sys->s = to_vec3(s, n, "reduced positions");
             sys->radius = to_vector(radius, n, "radius");
             sys->mass = to_vector(mass, n, "mass");
             sys->inertia = to_vector(inertia, n, "inertia");
             sys->cell.length = to_vec3(length, "cell length");
             sys->v.assign(n, Vec3::Zero());
             sys->w.assign(n, Vec3::Zero());
             sys->force.assign(n, Vec3::Zero());
             sys->torque.assign(n, Vec3::Zero());
             sys->skin = skin;
             return sys;
           }),
           py::arg("reduced_positions"), py::arg("radius"), py::arg("mass"), py::arg("inertia"),
           py::arg("cell_length"), py::arg("skin"))
      .def("set_law", [](HMSystem& sys, double e_tilde, double kt_over_kn, double friction, double damping_ratio) {
             sys.law = HertzMindlin{e_tilde, kt_over_kn, friction, damping_ratio};
           }, py::arg("e_tilde"), py::arg("kt_over_kn"), py::arg("friction"), py::arg("damping_ratio"))
      .def("set_control", [](HMSystem& sys, std::vector<AxisControl> modes, const carray<double>& strain_rate,
                             const carray<double>& target_stress, double cell_mass, double cell_damping_ratio,
                             double max_strain_rate) {
             if (modes.size() != 3) throw std::invalid_argument("one control mode per axis");
             for (int a = 0; a < 3; ++a) sys.control.mode[a] = modes[a];
             sys.control.strain_rate = to_vec3(strain_rate, "strain_rate");
             sys.control.target_stress = to_vec3(target_stress, "target_stress");
             sys.control.cell_mass = cell_mass;
             sys.control.cell_damping_ratio = cell_damping_ratio;
             sys.control.max_strain_rate = max_strain_rate;
           }, py::arg("modes"), py::arg("strain_rate"), py::arg("target_stress"), py::arg("cell_mass"),
           py::arg("cell_damping_ratio"), py::arg("max_strain_rate"))
      .def("compute_forces", [](HMSystem& sys, double dt) {
             py::gil_scoped_release release;
             sys.compute_forces(dt);
             sys.update_kinetic_stress();
           }, py::arg("dt"), "Forces, torques and measures at the current state (no motion).")
      .def("run", [](HMSystem& sys, index_t n_steps, double dt) {
             py::gil_scoped_release release;
             return sys.run(n_steps, dt);
           }, py::arg("n_steps"), py::arg("dt"), "Velocity-Verlet steps; False if the state became non-finite.")
      .def("rebuild", &HMSystem::rebuild, "Rebuild the Verlet list now (history carried).")
      .def_property("reduced_positions", [](const HMSystem& sys) { return from_vec3(sys.s); },
                    [](HMSystem& sys, const carray<double>& a) { sys.s = to_vec3(a, sys.size(), "reduced positions"); })
      .def_property("velocities", [](const HMSystem& sys) { return from_vec3(sys.v); },
                    [](HMSystem& sys, const carray<double>& a) { sys.v = to_vec3(a, sys.size(), "velocities"); })
      .def_property("spins", [](const HMSystem& sys) { return from_vec3(sys.w); },
                    [](HMSystem& sys, const carray<double>& a) { sys.w = to_vec3(a, sys.size(), "spins"); })
      .def_property("forces", [](const HMSystem& sys) { return from_vec3(sys.force); },
                    [](HMSystem& sys, const carray<double>& a) { sys.force = to_vec3(a, sys.size(), "forces"); })
      .def_property("torques", [](const HMSystem& sys) { return from_vec3(sys.torque); },
                    [](HMSystem& sys, const carray<double>& a) { sys.torque = to_vec3(a, sys.size(), "torques"); })
      .def_property("cell_length", [](const HMSystem& sys) { return from_vec3(sys.cell.length); },
                    [](HMSystem& sys, const carray<double>& a) { sys.cell.length = to_vec3(a, "cell length"); })
      .def_property("cell_rate", [](const HMSystem& sys) { return from_vec3(sys.cell.rate); },
                    [](HMSystem& sys, const carray<double>& a) { sys.cell.rate = to_vec3(a, "cell rate"); })
      .def_readwrite("time", &HMSystem::time)
      .def_readwrite("steps", &HMSystem::steps)
      .def_readwrite("skin", &HMSystem::skin)
      .def_readwrite("drag_rate", &HMSystem::drag_rate)
      .def_property_readonly("size", &HMSystem::size)
      .def_property_readonly("radius", [](const HMSystem& sys) { return carray<double>(sys.radius.size(), sys.radius.data()); })
      .def_property_readonly("stress", [](const HMSystem& sys) { return from_mat3(sys.stress()); })
      .def_property("contact_stress", [](const HMSystem& sys) { return from_mat3(sys.measures.contact_stress); },
                    [](HMSystem& sys, const carray<double>& a) { sys.measures.contact_stress = to_mat3(a, "contact_stress"); })
      .def_property("kinetic_stress", [](const HMSystem& sys) { return from_mat3(sys.measures.kinetic_stress); },
                    [](HMSystem& sys, const carray<double>& a) { sys.measures.kinetic_stress = to_mat3(a, "kinetic_stress"); })
      .def_property("voigt_modulus", [](const HMSystem& sys) { return from_vec3(sys.measures.voigt_modulus); },
                    [](HMSystem& sys, const carray<double>& a) { sys.measures.voigt_modulus = to_vec3(a, "voigt_modulus"); })
      .def_property("affine_viscosity", [](const HMSystem& sys) { return from_vec3(sys.measures.affine_viscosity); },
                    [](HMSystem& sys, const carray<double>& a) { sys.measures.affine_viscosity = to_vec3(a, "affine_viscosity"); })
      .def_property("affine_viscous_stress", [](const HMSystem& sys) { return from_mat3(sys.measures.affine_viscous_stress); },
                    [](HMSystem& sys, const carray<double>& a) { sys.measures.affine_viscous_stress = to_mat3(a, "affine_viscous_stress"); })
      .def_property_readonly("elastic_energy", [](const HMSystem& sys) { return sys.measures.elastic_energy; })
      .def_property_readonly("max_kn_over_mass", [](const HMSystem& sys) { return sys.measures.max_kn_over_mass; })
      .def_property_readonly("max_overlap_fraction", [](const HMSystem& sys) { return sys.measures.max_overlap_fraction; })
      .def_property_readonly("n_contacts", [](const HMSystem& sys) { return sys.measures.contacts; })
      .def_property_readonly("n_sliding", [](const HMSystem& sys) { return sys.measures.sliding; })
      .def_property_readonly("n_pairs", [](const HMSystem& sys) { return sys.list.size(); })
      .def_property_readonly("n_builds", [](const HMSystem& sys) { return sys.list.builds; })
      .def("kinetic_energy", [](const HMSystem& sys) { auto e = sys.kinetic_energy(); return py::make_tuple(e[0], e[1]); },
           "(translational, rotational) kinetic energy of the fluctuating motion, J.")
      .def("pairs", [](HMSystem& sys, bool contacts_only) {
             if (!sys.outputs_current) sys.refresh_outputs();   // a loaded state: none evaluated yet
             return pair_arrays(sys, contacts_only);
           },
           py::arg("contacts_only") = true, "Arrays of the listed pairs (or the contacts) and their history.")
      .def("list_state", [](const HMSystem& sys) {
             py::dict d = pair_arrays(sys, false);
             d["reference"] = from_vec3(sys.list.reference);
             d["reference_length"] = from_vec3(sys.list.reference_length);
             d["builds"] = sys.list.builds;
             return d;
           }, "The Verlet list with its history and build reference, for an exact restart.")
      .def("restore_list", [](HMSystem& sys, const carray<std::int64_t>& i, const carray<std::int64_t>& j,
                              const carray<double>& tangential, const carray<double>& normal, const carray<double>& kt,
                              const carray<double>& reference, const carray<double>& reference_length, index_t builds) {
             const index_t n = sys.size(), m = i.size();
             if (j.size() != m || kt.size() != m) throw std::invalid_argument("pair arrays differ in length");
             std::vector<std::int32_t> first(m), second(m);
             for (index_t p = 0; p < m; ++p) {
               first[p] = static_cast<std::int32_t>(i.data()[p]);
               second[p] = static_cast<std::int32_t>(j.data()[p]);
               if (first[p] < 0 || second[p] <= first[p] || second[p] >= n ||
                   (p > 0 && (first[p] < first[p - 1] || (first[p] == first[p - 1] && second[p] <= second[p - 1]))))
                 throw std::invalid_argument("pair list is not sorted (i < j, grouped by i, j increasing)");
             }
             const auto t = to_vec3(tangential, m, "tangential force");
             // the law does not read the previous normal: checked for shape, not kept
             (void)to_vec3(normal, m, "history normal");
             sys.history.resize(m);
             for (index_t p = 0; p < m; ++p) sys.history[p] = PairHistory{t[p], kt.data()[p]};
             sys.list.index_pairs(n, std::move(first), std::move(second));
             sys.list.reference = to_vec3(reference, n, "list reference");
             sys.list.reference_length = to_vec3(reference_length, "list reference length");
             sys.list.skin = sys.skin;
             sys.list.max_radius = *std::max_element(sys.radius.begin(), sys.radius.end());
             sys.list.builds = builds;
             sys.list_changed();
           }, py::arg("i"), py::arg("j"), py::arg("tangential_force"), py::arg("history_normal"),
           py::arg("tangential_stiffness"), py::arg("reference"), py::arg("reference_length"), py::arg("builds"));
}
