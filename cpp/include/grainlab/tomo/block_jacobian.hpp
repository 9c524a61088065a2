// Products with the block-sparse D-DPC Jacobian J (thesis (2.34)), for the matrix-free
// Levenberg-Marquardt step of python/grainlab/ddpc/correlate.py.
//
// J is kept in the layout grain_jacobian() writes: grain g's values on its footprint
// rectangles, angle by angle, rows then columns, kGrainDofs values per pixel -- i.e. for each
// footprint row a column-major (dofs x length) block.  In a dense pack a detector pixel sees
// tens of grains along its ray, so J^T J couples each grain with hundreds of others: assembling
// it costs ~k^2 products per pixel for k grains per ray and its factor fills in.  Conjugate
// gradients need only J v and J^T r, each one pass over the stored values (memory-bound), with
// the per-grain blocks J_g^T J_g (the Fisher blocks M(i), (3.12)) as block-Jacobi preconditioner.
//
// Determinism: J v is parallel over detector rows, each row summing its grains in index order;
// J^T r and the blocks are parallel over grains.  No thread writes another's output, so the
// results are bitwise independent of the thread count.
#pragma once

#include <Eigen/Core>
#include <stdexcept>
#include <vector>

#include "grainlab/common/types.hpp"

namespace grainlab::tomo {

class BlockJacobian {
 public:
  // footprints: (n_grains, n_angles, 4) [row0, row1, col0, col1); offsets: (n_grains + 1) first
  // value of each grain; values: offsets[n_grains] doubles.  The arrays are borrowed.
  BlockJacobian(index_t n_grains, index_t n_angles, index_t rows, index_t cols, int dofs,
                const index_t* footprints, const index_t* offsets, const double* values)
      : n_grains_(n_grains), n_angles_(n_angles), rows_(rows), cols_(cols), dofs_(dofs), fp_(footprints),
        offsets_(offsets), values_(values) {
    if (dofs != 3 && dofs != 6) throw std::invalid_argument("a grain has 3 (2D) or 6 (3D) motion parameters");
    // One span per (grain, angle, footprint row), bucketed by detector row in grain order.
    std::vector<index_t> count(static_cast<std::size_t>(n_angles * rows + 1), 0);
    for (index_t g = 0; g < n_grains; ++g)
      for (index_t a = 0; a < n_angles; ++a) {
        const index_t* f = fp(g, a);
        if (f[1] <= f[0] || f[3] <= f[2]) continue;
        for (index_t i = f[0]; i < f[1]; ++i) ++count[static_cast<std::size_t>(a * rows + i + 1)];
      }
    for (std::size_t k = 1; k < count.size(); ++k) count[k] += count[k - 1];
    row_start_ = count;
    spans_.resize(static_cast<std::size_t>(row_start_.back()));
    for (index_t g = 0; g < n_grains; ++g) {
      index_t v = offsets[g];
      for (index_t a = 0; a < n_angles; ++a) {
        const index_t* f = fp(g, a);
        if (f[1] <= f[0] || f[3] <= f[2]) continue;
        for (index_t i = f[0]; i < f[1]; ++i) {
          spans_[static_cast<std::size_t>(count[static_cast<std::size_t>(a * rows + i)]++)] = {g, f[2], f[3], v};
          v += (f[3] - f[2]) * dofs;
        }
      }
      if (v != offsets[g + 1]) throw std::invalid_argument("Jacobian offsets do not match the footprints");
    }
  }

  index_t n_pixels() const { return n_angles_ * rows_ * cols_; }
  index_t n_columns() const { return n_grains_ * dofs_; }
  int dofs() const { return dofs_; }

  // out (n_pixels) = J v, v (n_grains * dofs).
  void apply(const double* v, double* out) const {
    if (dofs_ == 6) return apply_t<6>(v, out);
    apply_t<3>(v, out);
  }
  // out (n_grains * dofs) = J^T r, r (n_pixels).
  void apply_transpose(const double* r, double* out) const {
    if (dofs_ == 6) return apply_transpose_t<6>(r, out);
    apply_transpose_t<3>(r, out);
  }
  // out (n_grains) = sum of x (n_pixels) over each grain's footprint: the share of a pixel
  // quantity (e.g. squared residuals) that grain g's motion can change.
  void footprint_sums(const double* x, double* out) const {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(dynamic, 1)
#endif
    for (index_t g = 0; g < n_grains_; ++g) {
      double acc = 0.0;
      for (index_t a = 0; a < n_angles_; ++a) {
        const index_t* f = fp(g, a);
        for (index_t i = f[0]; i < f[1]; ++i)
          for (index_t j = f[2]; j < f[3]; ++j) acc += x[(a * rows_ + i) * cols_ + j];
      }
      out[g] = acc;
    }
  }
  // out (n_grains, dofs, dofs) = J_g^T J_g, row-major.
  void gram_blocks(double* out) const {
    if (dofs_ == 6) return gram_blocks_t<6>(out);
    gram_blocks_t<3>(out);
  }

 private:
  struct Span {
    index_t grain, col0, col1, value;
  };
  template <int ND>
  using Block = Eigen::Map<const Eigen::Matrix<double, ND, Eigen::Dynamic>>;

  const index_t* fp(index_t g, index_t a) const { return fp_ + (g * n_angles_ + a) * 4; }

  template <int ND>
  void apply_t(const double* v, double* out) const {
    const index_t n_rows = n_angles_ * rows_;
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(dynamic, 4)
#endif
    for (index_t ai = 0; ai < n_rows; ++ai) {
      Eigen::Map<Eigen::VectorXd> row(out + ai * cols_, cols_);
      row.setZero();
      for (index_t s = row_start_[static_cast<std::size_t>(ai)]; s < row_start_[static_cast<std::size_t>(ai + 1)]; ++s) {
        const Span& sp = spans_[static_cast<std::size_t>(s)];
        const index_t len = sp.col1 - sp.col0;
        const Eigen::Map<const Eigen::Matrix<double, ND, 1>> vg(v + sp.grain * ND);
        row.segment(sp.col0, len).noalias() += Block<ND>(values_ + sp.value, ND, len).transpose() * vg;
      }
    }
  }

  template <int ND>
  void apply_transpose_t(const double* r, double* out) const {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(dynamic, 1)
#endif
    for (index_t g = 0; g < n_grains_; ++g) {
      Eigen::Matrix<double, ND, 1> acc = Eigen::Matrix<double, ND, 1>::Zero();
      index_t v = offsets_[g];
      for (index_t a = 0; a < n_angles_; ++a) {
        const index_t* f = fp(g, a);
        if (f[1] <= f[0] || f[3] <= f[2]) continue;
        const index_t len = f[3] - f[2];
        for (index_t i = f[0]; i < f[1]; ++i, v += len * ND) {
          const Eigen::Map<const Eigen::VectorXd> ri(r + (a * rows_ + i) * cols_ + f[2], len);
          acc.noalias() += Block<ND>(values_ + v, ND, len) * ri;
        }
      }
      Eigen::Map<Eigen::Matrix<double, ND, 1>>(out + g * ND) = acc;
    }
  }

  template <int ND>
  void gram_blocks_t(double* out) const {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(dynamic, 1)
#endif
    for (index_t g = 0; g < n_grains_; ++g) {
      const index_t n_pix = (offsets_[g + 1] - offsets_[g]) / ND;
      const Block<ND> b(values_ + offsets_[g], ND, n_pix);
      Eigen::Map<Eigen::Matrix<double, ND, ND, Eigen::RowMajor>>(out + g * ND * ND).noalias() = b * b.transpose();
    }
  }

  index_t n_grains_, n_angles_, rows_, cols_;
  int dofs_;
  const index_t* fp_;
  const index_t* offsets_;
  const double* values_;
  std::vector<index_t> row_start_;
  std::vector<Span> spans_;
};

}  // namespace grainlab::tomo
