// Verlet list with a skin, built from cell lists in reduced coordinates (deforming periodic
// cell, polydisperse radii).
//
// A pair (i < j) is listed when |r_ij| < R_i + R_j + skin at build time.  The list stays valid
// while no unlisted pair can have come into contact.  Write d_i = L o (s_i - s_i^0) for the
// displacement since the build (current cell) and rho = min_alpha L_alpha / L_alpha^0 for the
// cell shrinkage.  An unlisted pair has |r^0| >= R_i + R_j + skin, and now
//   |r| >= rho |r^0| - |d_i| - |d_j| >= rho (R_i + R_j + skin) - 2 d_max,
// so it cannot touch while 2 d_max < rho skin - (1 - rho) 2 R_max.  That is the rebuild test:
// exact for any cell deformation, with no assumption on how grains moved.
//
// Determinism: each grain's partners are collected independently and sorted, then the lists
// are concatenated in grain order, so the list (and everything computed in its order) does not
// depend on the thread count.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/dem/cell.hpp"
#include "grainlab/dem/contact_law.hpp"

namespace grainlab::dem {

struct NeighbourList {
  std::vector<std::int32_t> first, second;      // pair p = (first[p] < second[p])
  std::vector<index_t> first_offset;            // pairs with first == i: [first_offset[i], first_offset[i+1])
  std::vector<index_t> second_offset;           // CSR of pairs with second == i ...
  std::vector<index_t> second_pairs;            // ... as pair indices in increasing order
  std::vector<Vec3> reference;                  // s at build time
  Vec3 reference_length = Vec3::Ones();         // L at build time
  double skin = 0.0;
  double max_radius = 0.0;
  index_t builds = 0;

  index_t size() const { return static_cast<index_t>(first.size()); }

  // Largest squared displacement since the build, in the current cell.
  double max_displacement2(const Vec3& si, index_t i, const Vec3& length) const {
    return length.cwiseProduct(PeriodicCell::nearest_image(si - reference[i])).squaredNorm();
  }

  bool needs_rebuild(double d2max, const PeriodicCell& cell) const {
    const double rho = cell.length.cwiseQuotient(reference_length).minCoeff();
    const double margin = rho * skin - std::max(0.0, 1.0 - rho) * 2.0 * max_radius;
    return 2.0 * std::sqrt(d2max) >= margin;
  }

  bool needs_rebuild(const std::vector<Vec3>& s, const PeriodicCell& cell) const {
    if (reference.size() != s.size()) return true;
    const index_t n = static_cast<index_t>(s.size());
    double d2max = 0.0;
#pragma omp parallel for reduction(max : d2max) schedule(static)
    for (index_t i = 0; i < n; ++i) d2max = std::max(d2max, max_displacement2(s[i], i, cell.length));
    return needs_rebuild(d2max, cell);
  }

  // Rebuild from positions s (reduced) and carry the history of pairs listed before and after.
  void build(const std::vector<Vec3>& s, const std::vector<double>& radius, const PeriodicCell& cell,
             double skin_, std::vector<PairHistory>& history) {
    const index_t n = static_cast<index_t>(s.size());
    skin = skin_;
    max_radius = n ? *std::max_element(radius.begin(), radius.end()) : 0.0;
    const double reach = 2.0 * max_radius + skin;

    // Bins at least `reach` wide in every direction; fewer than 3 along an axis means every
    // bin is a neighbour along it (handled by visiting each distinct bin once).
    int nb[3];
    for (int a = 0; a < 3; ++a) nb[a] = std::max(1, static_cast<int>(std::floor(cell.length(a) / reach)));
    const index_t n_bins = static_cast<index_t>(nb[0]) * nb[1] * nb[2];
    std::vector<index_t> bin_of(n), bin_start(n_bins + 1, 0), bin_items(n);
    for (index_t i = 0; i < n; ++i) {
      index_t b = 0;
      for (int a = 0; a < 3; ++a) {
        int k = static_cast<int>(s[i](a) * nb[a]);
        k = std::min(std::max(k, 0), nb[a] - 1);
        b = b * nb[a] + k;
      }
      bin_of[i] = b;
      ++bin_start[b + 1];
    }
    for (index_t b = 0; b < n_bins; ++b) bin_start[b + 1] += bin_start[b];
    {
      std::vector<index_t> fill(bin_start.begin(), bin_start.end() - 1);
      for (index_t i = 0; i < n; ++i) bin_items[fill[bin_of[i]]++] = i;  // grain order within a bin
    }

    std::vector<std::vector<std::int32_t>> partners(n);
#pragma omp parallel for schedule(dynamic, 64)
    for (index_t i = 0; i < n; ++i) {
      int k[3];
      index_t b = bin_of[i];
      for (int a = 2; a >= 0; --a) { k[a] = static_cast<int>(b % nb[a]); b /= nb[a]; }
      int offs[3][3], counts[3];
      for (int a = 0; a < 3; ++a) {
        counts[a] = 0;
        for (int o = -1; o <= 1; ++o) {
          const int kk = ((k[a] + o) % nb[a] + nb[a]) % nb[a];
          bool seen = false;
          for (int q = 0; q < counts[a]; ++q) seen |= offs[a][q] == kk;
          if (!seen) offs[a][counts[a]++] = kk;
        }
      }
      auto& mine = partners[i];
      for (int x = 0; x < counts[0]; ++x)
        for (int y = 0; y < counts[1]; ++y)
          for (int z = 0; z < counts[2]; ++z) {
            const index_t bb = (static_cast<index_t>(offs[0][x]) * nb[1] + offs[1][y]) * nb[2] + offs[2][z];
            for (index_t q = bin_start[bb]; q < bin_start[bb + 1]; ++q) {
              const index_t j = bin_items[q];
              if (j <= i) continue;
              const double cut = radius[i] + radius[j] + skin;
              if (cell.branch(s[i], s[j]).squaredNorm() < cut * cut) mine.push_back(static_cast<std::int32_t>(j));
            }
          }
      std::sort(mine.begin(), mine.end());
    }

    std::vector<index_t> new_offset(n + 1, 0);
    for (index_t i = 0; i < n; ++i) new_offset[i + 1] = new_offset[i] + static_cast<index_t>(partners[i].size());
    const index_t n_pairs = new_offset[n];
    std::vector<std::int32_t> new_first(n_pairs), new_second(n_pairs);
    std::vector<PairHistory> new_history(n_pairs);
    const bool have_old = static_cast<index_t>(first_offset.size()) == n + 1;
#pragma omp parallel for schedule(static)
    for (index_t i = 0; i < n; ++i) {
      index_t p = new_offset[i];
      index_t q = have_old ? first_offset[i] : 0;
      const index_t q_end = have_old ? first_offset[i + 1] : 0;
      for (const std::int32_t j : partners[i]) {
        new_first[p] = static_cast<std::int32_t>(i);
        new_second[p] = j;
        while (q < q_end && second[q] < j) ++q;             // both sorted by partner: a merge
        if (q < q_end && second[q] == j) new_history[p] = history[q];
        ++p;
      }
    }
    history.swap(new_history);
    index_pairs(n, std::move(new_first), std::move(new_second));
    reference = s;
    reference_length = cell.length;
    ++builds;
  }

  // Install a pair list (grouped by first grain, partners increasing) and index it: the
  // offsets of each grain's pairs as first, and the CSR of its pairs as second.
  void index_pairs(index_t n, std::vector<std::int32_t> first_, std::vector<std::int32_t> second_) {
    first = std::move(first_);
    second = std::move(second_);
    const index_t n_pairs = size();
    first_offset.assign(n + 1, 0);
    second_offset.assign(n + 1, 0);
    for (index_t p = 0; p < n_pairs; ++p) {
      ++first_offset[first[p] + 1];
      ++second_offset[second[p] + 1];
    }
    for (index_t i = 0; i < n; ++i) {
      first_offset[i + 1] += first_offset[i];
      second_offset[i + 1] += second_offset[i];
    }
    second_pairs.resize(n_pairs);
    std::vector<index_t> fill(second_offset.begin(), second_offset.end() - 1);
    for (index_t p = 0; p < n_pairs; ++p) second_pairs[fill[second[p]]++] = p;
  }
};

}  // namespace grainlab::dem
