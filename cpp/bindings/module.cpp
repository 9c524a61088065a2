// grainlab._core: one extension, one submodule per domain (tomo, dem).
#include <pybind11/pybind11.h>

#include "grainlab/common/parallel.hpp"

namespace py = pybind11;

void bind_tomo(py::module_& m);
void bind_dem(py::module_& m);

PYBIND11_MODULE(_core, m) {
  m.doc() = "grainlab compute core (C++/OpenMP)";
  m.def("has_openmp", &grainlab::has_openmp, "Whether the core was built with OpenMP.");
  m.def("get_max_threads", &grainlab::max_threads, "Threads the next parallel region will use.");
  m.def("set_num_threads", [](int n) {
    if (n < 1) throw std::invalid_argument("number of threads must be >= 1");
    grainlab::set_num_threads(n);
  }, py::arg("n"), "Set the number of OpenMP threads used by the kernels.");
  auto tomo = m.def_submodule("tomo", "Ray tracing: forward projection, adjoint, grain projection.");
  bind_tomo(tomo);
  auto dem = m.def_submodule("dem", "Discrete elements: Hertz-Mindlin spheres in a periodic cell.");
  bind_dem(dem);
}
