// OpenMP is optional at build time (GRAINLAB_HAS_OPENMP); these wrappers keep kernels free of
// #ifdefs and let Python ask at run time what it got.
#pragma once

#ifdef GRAINLAB_HAS_OPENMP
#include <omp.h>
#endif

namespace grainlab {

inline bool has_openmp() {
#ifdef GRAINLAB_HAS_OPENMP
  return true;
#else
  return false;
#endif
}

inline int max_threads() {
#ifdef GRAINLAB_HAS_OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

// Threads in the current parallel region (1 outside one).
inline int team_size() {
#ifdef GRAINLAB_HAS_OPENMP
  return omp_get_num_threads();
#else
  return 1;
#endif
}

inline int thread_id() {
#ifdef GRAINLAB_HAS_OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}

inline void set_num_threads(int n) {
#ifdef GRAINLAB_HAS_OPENMP
  omp_set_num_threads(n);
#else
  (void)n;
#endif
}

}  // namespace grainlab
