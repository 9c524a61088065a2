// Assembly of the stiffness matrix K = G^T Kc G of an equilibrated contact network
// (thesis (5.1)-(5.7), appendix A (A.1)-(A.6); Agnolin & Roux 2007c).
//
// Degrees of freedom: for each grain a (0..n-1) the fluctuating displacement u~_a (3) and the
// small rotation theta_a (3), dofs 6a..6a+5; then the 6 components of the global strain in
// Voigt order (e11, e22, e33, g23, g31, g12) with engineering shears g = 2 e, compression
// positive, dofs 6n..6n+5.  The relative displacement of contact c = (i -> j) is (A.3)
//   du_c = u~_i + theta_i x l_i n - u~_j + theta_j x l_j n + eps . r_ij,
// so its conjugate loads are the grain forces, the torques and Omega * delta sigma (Voigt),
// and K U = delta F_ext (5.3).  The contact block Kc_c = K_T I + (K_N - K_T) n n^T is (A.2) in
// the global frame.  With a non-zero `geometric` coefficient g_c = F_N / |r_ij| the block also
// carries the pre-stress term of the normal forces, -g_c (I - n n^T) acting on the relative
// displacement of the centres (the turn of n under a transverse motion; the symmetric part of
// the Agnolin-Roux correction, exact for central forces).
//
// Assembly is row-owned: each grain builds its own 6 rows (its diagonal block, one block per
// distinct neighbour in increasing index, its strain coupling) from its incident contacts in a
// fixed order, and writes the transposed coupling into the strain rows at its own columns.
// No two threads write the same entry and every sum has a fixed order, so the matrix is
// bitwise independent of the thread count.  The strain-strain block is summed over fixed-size
// blocks of contacts added in order.
#pragma once

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/dem/cell.hpp"

namespace grainlab::dem {

using Mat6 = Mat<6>;
using Mat36 = Eigen::Matrix<double, 3, 6>;

// The contact network, already restricted to the grains kept (rattlers removed).
struct StiffnessNetwork {
  index_t n_grains = 0;
  std::vector<index_t> first, second;   // grains of each contact (first != second)
  std::vector<Vec3> normal;             // unit n, first -> second
  std::vector<Vec3> branch;             // r_ij, first -> nearest image of second (m)
  std::vector<double> lever_first, lever_second;  // distances centre -> contact point (m)
  std::vector<double> kn, kt;           // contact stiffnesses (N/m)
  std::vector<double> geometric;        // F_N / |r| (N/m) or 0
  index_t size() const { return static_cast<index_t>(first.size()); }
};

// Full symmetric matrix in CSR (both triangles), dimension 6 n + 6.
struct CsrMatrix {
  index_t rows = 0;
  std::vector<index_t> indptr, indices;
  std::vector<double> data;
};

namespace detail {

inline Mat3 cross_matrix(const Vec3& a) {  // [a]x b = a x b
  Mat3 m;
  m << 0.0, -a(2), a(1), a(2), 0.0, -a(0), -a(1), a(0), 0.0;
  return m;
}

// d(eps . r)/d(e): columns e11, e22, e33, g23, g31, g12 (engineering shear: eps_23 = g23 / 2).
inline Mat36 strain_map(const Vec3& r) {
  Mat36 e = Mat36::Zero();
  e(0, 0) = r(0);
  e(1, 1) = r(1);
  e(2, 2) = r(2);
  e(1, 3) = 0.5 * r(2);
  e(2, 3) = 0.5 * r(1);
  e(0, 4) = 0.5 * r(2);
  e(2, 4) = 0.5 * r(0);
  e(0, 5) = 0.5 * r(1);
  e(1, 5) = 0.5 * r(0);
  return e;
}

// The three pieces of du_c and of the centre displacement dc_c as 3x6 maps:
// du = M_first x_first + M_second x_second + E e,   dc = T_first x_first + T_second x_second + E e.
struct ContactMaps {
  Mat36 m[2], t[2], e;
  Mat3 k3, p3;  // material block and pre-stress projector (times g)
};

inline ContactMaps contact_maps(const StiffnessNetwork& net, index_t c) {
  ContactMaps cm;
  const Vec3& n = net.normal[c];
  const double lever[2] = {net.lever_first[c], net.lever_second[c]};
  const double sign[2] = {1.0, -1.0};
  for (int s = 0; s < 2; ++s) {
    cm.m[s].leftCols<3>() = sign[s] * Mat3::Identity();
    cm.m[s].rightCols<3>() = -cross_matrix(lever[s] * n);   // theta x (l n) = -[l n]x theta
    cm.t[s].leftCols<3>() = sign[s] * Mat3::Identity();
    cm.t[s].rightCols<3>().setZero();
  }
  cm.e = strain_map(net.branch[c]);
  const Mat3 nn = n * n.transpose();
  cm.k3 = net.kt[c] * Mat3::Identity() + (net.kn[c] - net.kt[c]) * nn;
  cm.p3 = net.geometric[c] * (Mat3::Identity() - nn);
  return cm;
}

}  // namespace detail

inline CsrMatrix assemble_stiffness(const StiffnessNetwork& net) {
  const index_t n = net.n_grains, nc = net.size();
  for (index_t c = 0; c < nc; ++c)
    if (net.first[c] < 0 || net.first[c] >= n || net.second[c] < 0 || net.second[c] >= n ||
        net.first[c] == net.second[c])
      throw std::invalid_argument("stiffness network: contact grains out of range or equal");

  // Incidence lists, each grain's contacts ordered by (other grain, contact): fixed order.
  std::vector<index_t> inc_ptr(n + 1, 0);
  for (index_t c = 0; c < nc; ++c) {
    ++inc_ptr[net.first[c] + 1];
    ++inc_ptr[net.second[c] + 1];
  }
  for (index_t a = 0; a < n; ++a) inc_ptr[a + 1] += inc_ptr[a];
  std::vector<index_t> inc(inc_ptr[n]);
  {
    std::vector<index_t> fill(inc_ptr.begin(), inc_ptr.end() - 1);
    for (index_t c = 0; c < nc; ++c) {
      inc[fill[net.first[c]]++] = c;
      inc[fill[net.second[c]]++] = c;
    }
  }
  auto other = [&](index_t a, index_t c) { return net.first[c] == a ? net.second[c] : net.first[c]; };
  // Distinct block columns of each grain row (itself and its neighbours, increasing).
  std::vector<index_t> col_ptr(n + 1, 0);
  std::vector<std::vector<index_t>> block_cols(n);
#pragma omp parallel for schedule(static)
  for (index_t a = 0; a < n; ++a) {
    std::sort(inc.begin() + inc_ptr[a], inc.begin() + inc_ptr[a + 1], [&](index_t x, index_t y) {
      const index_t ox = other(a, x), oy = other(a, y);
      return ox != oy ? ox < oy : x < y;
    });
    auto& cols = block_cols[a];
    cols.reserve(inc_ptr[a + 1] - inc_ptr[a] + 1);
    bool self_done = false;
    for (index_t q = inc_ptr[a]; q < inc_ptr[a + 1]; ++q) {
      const index_t b = other(a, inc[q]);
      if (!self_done && b > a) {
        cols.push_back(a);
        self_done = true;
      }
      if (cols.empty() || cols.back() != b) cols.push_back(b);
    }
    if (!self_done) cols.push_back(a);
  }
  for (index_t a = 0; a < n; ++a) col_ptr[a + 1] = col_ptr[a] + static_cast<index_t>(block_cols[a].size());

  CsrMatrix out;
  const index_t dofs = 6 * n + 6;
  out.rows = dofs;
  out.indptr.assign(dofs + 1, 0);
  for (index_t a = 0; a < n; ++a) {
    const index_t width = 6 * (col_ptr[a + 1] - col_ptr[a]) + 6;
    for (int k = 0; k < 6; ++k) out.indptr[6 * a + k + 1] = width;
  }
  for (int k = 0; k < 6; ++k) out.indptr[6 * n + k + 1] = dofs;
  for (index_t r = 0; r < dofs; ++r) out.indptr[r + 1] += out.indptr[r];
  out.indices.resize(out.indptr[dofs]);
  out.data.assign(out.indptr[dofs], 0.0);

  // Strain rows: all columns, in order.
  for (int k = 0; k < 6; ++k) {
    const index_t start = out.indptr[6 * n + k];
    for (index_t col = 0; col < dofs; ++col) out.indices[start + col] = col;
  }

#pragma omp parallel for schedule(dynamic, 64)
  for (index_t a = 0; a < n; ++a) {
    const auto& cols = block_cols[a];
    const index_t nb = static_cast<index_t>(cols.size());
    std::vector<Mat6> blocks(nb, Mat6::Zero());
    Mat6 coupling = Mat6::Zero();   // rows: dofs of a, columns: strain
    const index_t self = std::lower_bound(cols.begin(), cols.end(), a) - cols.begin();
    index_t slot = 0;
    for (index_t q = inc_ptr[a]; q < inc_ptr[a + 1]; ++q) {
      const index_t c = inc[q];
      const index_t b = other(a, c);
      while (cols[slot] != b) ++slot;  // incidence is sorted by b: the slot only moves forward
      const int sa = net.first[c] == a ? 0 : 1, sb = 1 - sa;
      const detail::ContactMaps cm = detail::contact_maps(net, c);
      const Mat36 ka = cm.k3 * cm.m[sa], ga = cm.p3 * cm.t[sa];
      blocks[self] += cm.m[sa].transpose() * ka - cm.t[sa].transpose() * ga;
      blocks[slot] += ka.transpose() * cm.m[sb] - ga.transpose() * cm.t[sb];
      coupling += ka.transpose() * cm.e - ga.transpose() * cm.e;
    }
    for (int k = 0; k < 6; ++k) {
      index_t pos = out.indptr[6 * a + k];
      for (index_t s = 0; s < nb; ++s)
        for (int l = 0; l < 6; ++l) {
          out.indices[pos] = 6 * cols[s] + l;
          out.data[pos++] = blocks[s](k, l);
        }
      for (int l = 0; l < 6; ++l) {
        out.indices[pos] = 6 * n + l;
        out.data[pos++] = coupling(k, l);
      }
    }
    for (int l = 0; l < 6; ++l)
      for (int k = 0; k < 6; ++k) out.data[out.indptr[6 * n + l] + 6 * a + k] = coupling(k, l);
  }

  // Strain-strain block: fixed blocks of contacts, added in block order.
  constexpr index_t kBlock = 1024;
  const index_t n_blocks = (nc + kBlock - 1) / kBlock;
  std::vector<Mat6> partial(n_blocks, Mat6::Zero());
#pragma omp parallel for schedule(static)
  for (index_t blk = 0; blk < n_blocks; ++blk) {
    const index_t end = std::min(nc, (blk + 1) * kBlock);
    for (index_t c = blk * kBlock; c < end; ++c) {
      const detail::ContactMaps cm = detail::contact_maps(net, c);
      partial[blk] += cm.e.transpose() * (cm.k3 - cm.p3) * cm.e;
    }
  }
  Mat6 strain = Mat6::Zero();
  for (const Mat6& p : partial) strain += p;
  for (int k = 0; k < 6; ++k)
    for (int l = 0; l < 6; ++l) out.data[out.indptr[6 * n + k] + 6 * n + l] = strain(k, l);
  return out;
}

}  // namespace grainlab::dem
