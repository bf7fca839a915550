// The compiled QP stage of the whole-body controller: build, solve, check (controllers/qp.py, "compiled" core).
//
// The same problem as WholeBodyQP.build in controllers/qp.py, in the reduced variables y = [qdd; f] with the
// torques substituted from the actuated rows of the equation of motion (tau = E y + h_a, E = [M_a, -Jc_a^T]):
//
//   min 1/2 y^T H y + g^T y   s.t.   A y = b (floating-base EoM rows),   l <= C y <= u,   l_box <= y <= u_box
//
//   H = reg_tau E^T E + J^T W J (qdd block) + diag(reg),   g = reg_tau E^T h_a - J^T W rhs (qdd block)
//   C = [friction pyramids; centre-of-pressure rows; E],   box: contact forces and joint accelerations
//
// solved by proxsuite's dense ProxQP (box-constraint mode) with the settings of controllers/solvers.py's
// ProxsuiteSolver, and checked as WholeBodyQP._residual_if_acceptable does (status, finite, runaway, full EoM
// residual on [qdd; tau; f], every bound). The fallback levels stay in Python: this class solves and checks one
// attempt at a time. The Python build is the reference: tests/test_tick.py checks this one against it.
//
// The task rows (CoM, frame, orientation and posture tasks: controllers/tasks/) can be formed here too, from the
// kinematics Pinocchio computed and the tasks' references: the same formulas as their Python error_terms, which
// stay the reference (tests/test_tick.py compares the two). Any other task adds its Python-computed rows.
//
// Reproducible by construction: no OpenMP (PROXSUITE_ENABLE_OPENMP undefined), no run-time instruction-set
// dispatch (built for the baseline x86-64 instruction set), so the same inputs give the same bits.

#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <initializer_list>
#include <optional>
#include <proxsuite/proxqp/dense/dense.hpp>
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;
namespace pq = proxsuite::proxqp;

using Eigen::Index;
using Mat = Eigen::MatrixXd;  // column-major, proxsuite's layout
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;  // numpy's (C order)
using Vec = Eigen::VectorXd;
// Inputs map numpy arrays of either memory order without a copy (pybind11 converts a mismatched order by copying,
// which costs more than the whole build); they are read once, into the column-major workspace.
using MatIn = Eigen::Ref<const Mat, 0, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>>;
using VecIn = Eigen::Ref<const Vec, 0, Eigen::InnerStride<>>;
using Mask = Eigen::Matrix<bool, Eigen::Dynamic, 1>;

namespace {

constexpr double kInf = 1e20;  // proxsuite treats |bound| >= 1e20 as infinite (as qp.py's _INF)
constexpr double kPi = 3.14159265358979323846;

const char* status_name(pq::QPSolverOutput s) {
  switch (s) {
    case pq::QPSolverOutput::PROXQP_SOLVED: return "PROXQP_SOLVED";
    case pq::QPSolverOutput::PROXQP_MAX_ITER_REACHED: return "PROXQP_MAX_ITER_REACHED";
    case pq::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE: return "PROXQP_PRIMAL_INFEASIBLE";
    case pq::QPSolverOutput::PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: return "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE";
    case pq::QPSolverOutput::PROXQP_DUAL_INFEASIBLE: return "PROXQP_DUAL_INFEASIBLE";
    case pq::QPSolverOutput::PROXQP_NOT_RUN: return "PROXQP_NOT_RUN";
  }
  return "UNKNOWN";
}

void check_shape(const char* what, Index rows, Index cols, Index want_rows, Index want_cols) {
  if (rows != want_rows || cols != want_cols) {
    throw std::invalid_argument(std::string("WbcQPCore: ") + what + " must have shape (" +
                                std::to_string(want_rows) + ", " + std::to_string(want_cols) + "), got (" +
                                std::to_string(rows) + ", " + std::to_string(cols) + ")");
  }
}

// log on SO(3): the rotation vector w with exp([w]x) = R, |w| in [0, pi] (as pinocchio.log3).
Eigen::Vector3d log3(const Eigen::Matrix3d& R) {
  const Eigen::Vector3d vee(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));  // 2 sin(theta) axis
  const double c = std::min(1.0, std::max(-1.0, 0.5 * (R.trace() - 1.0)));
  const double theta = std::acos(c);
  if (theta < 1e-4) {  // theta / (2 sin theta) = (1 + theta^2 / 6 + 7 theta^4 / 360) / 2
    const double t2 = theta * theta;
    return 0.5 * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0) * vee;
  }
  if (theta < kPi - 1e-3) return theta / (2.0 * std::sin(theta)) * vee;
  // Near pi sin(theta) vanishes: the axis from the diagonal of R = I + (1 - cos) (a a^T - I) + sin [a]x, its sign
  // from the (small) antisymmetric part.
  Eigen::Vector3d a;
  const double k = 1.0 - c;
  for (int i = 0; i < 3; ++i) a[i] = std::sqrt(std::max(0.0, (R(i, i) - c) / k));
  int big = 0;
  a.maxCoeff(&big);
  const double s_big = vee[big] >= 0.0 ? 1.0 : -1.0;
  a[big] *= s_big;
  for (int i = 0; i < 3; ++i) {
    if (i == big) continue;
    const double sym = R(i, big) + R(big, i);  // 2 (1 - cos) a_i a_big
    a[i] = sym / (2.0 * k * a[big]);
  }
  return theta * a.normalized();
}

// Every vector of a task's inputs has the task's dimension (Eigen does not check sizes in a release build).
void check_sizes(const char* task, Index n, std::initializer_list<const VecIn*> vectors) {
  for (const VecIn* v : vectors) {
    if (v->size() != n) {
      throw std::invalid_argument(std::string("WbcQPCore: every vector of a ") + task + " task has size " +
                                  std::to_string(n) + ", got one of size " + std::to_string(v->size()));
    }
  }
}

void check_rotation(const char* what, const MatIn& R) { check_shape(what, R.rows(), R.cols(), 3, 3); }

}  // namespace

// One attempt's result; the arrays are those of the attempt (meaningful when `accepted`).
struct Attempt {
  bool accepted;
  std::string status;
  int iterations;
  double solve_s;            // update + solve, seconds
  double eom_residual;       // NaN unless accepted
  double friction_violation; // N, of the accepted forces against the true cone (0 if admissible)
  double torque_violation;   // N m, of the accepted torques against the limits, before clipping
  Vec qdd;
  Vec tau;                   // clipped to the limits
  RowMat f;                  // (nc, 3)
};

class WbcQPCore {
 public:
  WbcQPCore(int nv, int na, const RowMat& pyramid, const RowMat& cop_rows, int points_per_foot,
            const RowMat& lever_arms, const Vec& tau_max,
            const Vec& q_lower, const Vec& q_upper, double mu, double fz_min, double fz_max, double reg_qdd,
            double reg_tau, double reg_f, double qdd_max, double limit_horizon_s, double limit_margin_rad,
            double eom_tol, double bound_tol, double qdd_runaway, double eps_abs, double eps_primal_inf,
            int max_iter, double mu_in, double mu_eq, double rho)
      : nv_(nv), na_(na), nb_(nv - na), nc_(cop_rows.rows()), nf_(pyramid.rows()), ppf_(points_per_foot),
        n_(nv + 3 * cop_rows.rows()), mu_(mu), fz_min_(fz_min), fz_max_(fz_max), reg_tau_(reg_tau),
        qdd_max_(qdd_max), horizon_(limit_horizon_s), eom_tol_(eom_tol), bound_tol_(bound_tol),
        qdd_runaway_(qdd_runaway), eps_abs_(eps_abs), eps_primal_inf_(eps_primal_inf), max_iter_(max_iter),
        mu_in_(mu_in), mu_eq_(mu_eq), rho_(rho), tau_max_(tau_max) {
    if (nv <= na || na <= 0) throw std::invalid_argument("WbcQPCore: need nv > na > 0");
    check_shape("pyramid", pyramid.rows(), pyramid.cols(), nf_, 3);
    check_shape("cop_rows", cop_rows.rows(), cop_rows.cols(), nc_, nc_);
    check_shape("tau_max", tau_max.size(), 1, na, 1);
    check_shape("q_lower", q_lower.size(), 1, na, 1);
    check_shape("q_upper", q_upper.size(), 1, na, 1);
    if (ppf_ <= 0 || nc_ != 2 * ppf_) throw std::invalid_argument("WbcQPCore: two feet of points_per_foot points");
    check_shape("lever_arms", lever_arms.rows(), lever_arms.cols(), nc_, 3);
    lever_arms_ = lever_arms;
    n_friction_ = nc_ * nf_;
    n_in_ = n_friction_ + nc_ + na_;
    H_.setZero(n_, n_);
    g_.setZero(n_);
    A_.setZero(nb_, n_);
    b_.setZero(nb_);
    C_.setZero(n_in_, n_);
    for (Index k = 0; k < nc_; ++k) C_.block(k * nf_, nv_ + 3 * k, nf_, 3) = pyramid;
    for (Index k = 0; k < nc_; ++k) C_.row(n_friction_ + k)(Eigen::seqN(nv_ + 2, nc_, 3)) = cop_rows.row(k);
    l_.setConstant(n_in_, -kInf);
    u_.setZero(n_in_);
    l_.segment(n_friction_, nc_).setZero();
    u_.segment(n_friction_, nc_).setConstant(kInf);
    l_box_.setConstant(n_, -kInf);
    u_box_.setConstant(n_, kInf);
    reg_diag_.resize(n_);
    reg_diag_.head(nv_).setConstant(reg_qdd);
    reg_diag_.tail(n_ - nv_).setConstant(reg_f);
    const double T2 = limit_horizon_s * limit_horizon_s;
    limit_lo_ = 2.0 * (q_lower.array() + limit_margin_rad) / T2;
    limit_hi_ = 2.0 * (q_upper.array() - limit_margin_rad) / T2;
    M_.setZero(nv_, nv_);
    h_.setZero(nv_);
    Jc_.setZero(3 * nc_, nv_);
    x_.setZero(n_);
    tau_.setZero(na_);
  }

  // The QP at the robot's current state: M (nv, nv) and h (nv) from Pinocchio; each sole's LOCAL_WORLD_ALIGNED
  // Jacobian (6, nv) and rotation (3, 3), left then right (the contact points' Jacobians follow from them and the
  // points' lever arms); J (k, nv), w (k), rhs (k) the stacked task rows; qj, vj (na) the joint positions and
  // velocities; mask (nc) the active contact points.
  void build(const MatIn& M, const VecIn& h, const MatIn& J_left, const MatIn& R_left, const MatIn& J_right,
             const MatIn& R_right, const MatIn& J, const VecIn& w, const VecIn& rhs, const VecIn& qj,
             const VecIn& vj, const Mask& mask) {
    check_shape("M", M.rows(), M.cols(), nv_, nv_);
    check_shape("h", h.size(), 1, nv_, 1);
    check_shape("J_left", J_left.rows(), J_left.cols(), 6, nv_);
    check_shape("J_right", J_right.rows(), J_right.cols(), 6, nv_);
    check_shape("R_left", R_left.rows(), R_left.cols(), 3, 3);
    check_shape("R_right", R_right.rows(), R_right.cols(), 3, 3);
    check_shape("J", J.rows(), J.cols(), w.size(), nv_);
    check_shape("rhs", rhs.size(), 1, w.size(), 1);
    check_shape("qj", qj.size(), 1, na_, 1);
    check_shape("vj", vj.size(), 1, na_, 1);
    check_shape("mask", mask.size(), 1, nc_, 1);
    M_ = M;
    h_ = h;
    point_jacobians(0, J_left, R_left);
    point_jacobians(1, J_right, R_right);
    const Index nf3 = 3 * nc_;
    A_.leftCols(nv_) = M_.topRows(nb_);
    A_.rightCols(nf3) = -Jc_.leftCols(nb_).transpose();
    b_ = -h_.head(nb_);
    auto E = C_.bottomRows(na_);
    E.leftCols(nv_) = M_.bottomRows(na_);
    E.rightCols(nf3) = -Jc_.rightCols(na_).transpose();
    const auto h_a = h_.tail(na_);
    l_.tail(na_) = -tau_max_ - h_a;
    u_.tail(na_) = tau_max_ - h_a;

    // H's lower triangle from the rows' outer products, each over its nonzeros only (see add_gram); then mirrored.
    H_.setZero();
    add_gram(E, nullptr, reg_tau_, n_);
    add_gram(J, &w, 1.0, nv_);
    H_.triangularView<Eigen::StrictlyUpper>() = H_.transpose();
    H_.diagonal() += reg_diag_;
    g_.noalias() = E.transpose() * h_a;
    g_ *= reg_tau_;
    wrhs_ = w.cwiseProduct(rhs);
    g_.head(nv_).noalias() -= J.transpose() * wrhs_;

    if (mask_.size() != mask.size() || mask_ != mask) set_contact_bounds(mask);
    joint_acceleration_bounds(qj, vj);
  }

  // ---------------------------------------------------------------- task rows
  // Each tick: clear_rows(q, v), one add_* per enabled task (the controller's order), then build_rows. Every task
  // row is  weight (J qdd - rhs),  rhs = a_ref + kp e + kd e_dot - J_dot v  (controllers/tasks/base.py).
  void clear_rows(const VecIn& q, const VecIn& v) {
    check_shape("q", q.size(), 1, nv_ + 1, 1);
    check_shape("v", v.size(), 1, nv_, 1);
    q_ = q;
    v_ = v;
    k_ = 0;
  }

  // Rows computed elsewhere (a Python task's term): J (m, nv), rhs (m), w (m).
  void add_rows(const MatIn& J, const VecIn& rhs, const VecIn& w) {
    check_shape("J", J.rows(), J.cols(), w.size(), nv_);
    check_shape("rhs", rhs.size(), 1, w.size(), 1);
    const Index m = w.size();
    auto rows = grow(m);
    rows.J = J;
    rows.rhs = rhs;
    rows.w = w;
  }

  // CoM: e = ref - c, e_dot = vel_ref - c_dot, drift = the CoM acceleration at qdd = 0; J = Jcom (3, nv).
  void add_com(const VecIn& c, const VecIn& c_dot, const VecIn& drift, const MatIn& Jcom, const VecIn& ref,
               const VecIn& vel_ref, const VecIn& acc_ref, const VecIn& kp, const VecIn& kd, const VecIn& w) {
    check_shape("Jcom", Jcom.rows(), Jcom.cols(), 3, nv_);
    check_sizes("CoM", 3, {&c, &c_dot, &drift, &ref, &vel_ref, &acc_ref, &kp, &kd, &w});
    auto rows = grow(3);
    rows.J = Jcom;
    rows.rhs = acc_ref + kp.cwiseProduct(ref - c) + kd.cwiseProduct(vel_ref - c_dot) - drift;
    rows.w = w;
  }

  // Frame (6): e = [p_ref - p; log3(R_ref R^T)], e_dot = vel_ref - J v; J, drift: LOCAL_WORLD_ALIGNED (6, nv), (6).
  void add_frame(const VecIn& p, const MatIn& R, const MatIn& J, const VecIn& drift, const VecIn& p_ref,
                 const MatIn& R_ref, const VecIn& vel_ref, const VecIn& acc_ref, const VecIn& kp, const VecIn& kd,
                 const VecIn& w) {
    check_shape("J", J.rows(), J.cols(), 6, nv_);
    check_sizes("frame", 3, {&p, &p_ref});
    check_sizes("frame", 6, {&drift, &vel_ref, &acc_ref, &kp, &kd, &w});
    check_rotation("R", R);
    check_rotation("R_ref", R_ref);
    Eigen::Matrix<double, 6, 1> e;
    e.head<3>() = p_ref - p;
    e.tail<3>() = log3(R_ref * R.transpose());
    auto rows = grow(6);
    rows.J = J;
    rows.rhs = acc_ref + kp.cwiseProduct(e) + kd.cwiseProduct(vel_ref - J * v_) - drift;
    rows.w = w;
  }

  // Orientation (3): the angular half of a frame task (J, drift: the frame's (6, nv), (6); rows 3:6 used).
  void add_orientation(const MatIn& R, const MatIn& J, const VecIn& drift, const MatIn& R_ref, const VecIn& vel_ref,
                       const VecIn& acc_ref, const VecIn& kp, const VecIn& kd, const VecIn& w) {
    check_shape("J", J.rows(), J.cols(), 6, nv_);
    check_sizes("orientation", 6, {&drift});
    check_sizes("orientation", 3, {&vel_ref, &acc_ref, &kp, &kd, &w});
    check_rotation("R", R);
    check_rotation("R_ref", R_ref);
    const auto Ja = J.bottomRows(3);
    const Eigen::Vector3d e = log3(R_ref * R.transpose());
    auto rows = grow(3);
    rows.J = Ja;
    rows.rhs = acc_ref + kp.cwiseProduct(e) + kd.cwiseProduct(vel_ref - Ja * v_) - drift.tail(3);
    rows.w = w;
  }

  // Posture (na): e = ref - q_joints, e_dot = vel_ref - v_joints, J = the joints' selection, no drift.
  void add_posture(const VecIn& ref, const VecIn& vel_ref, const VecIn& acc_ref, const VecIn& kp, const VecIn& kd,
                   const VecIn& w) {
    check_sizes("posture", na_, {&ref, &vel_ref, &acc_ref, &kp, &kd, &w});
    auto rows = grow(na_);
    rows.J.setZero();
    rows.J.rightCols(na_).setIdentity();
    rows.rhs = acc_ref + kp.cwiseProduct(ref - q_.tail(na_)) + kd.cwiseProduct(vel_ref - v_.tail(na_));
    rows.w = w;
  }

  // The rows added since clear_rows, as (J, w, rhs) copies (for tests).
  py::tuple rows() const {
    return py::make_tuple(RowMat(J_rows_.topRows(k_)), Vec(w_rows_.head(k_)), Vec(rhs_rows_.head(k_)));
  }

  // build() with the rows added since clear_rows as the task terms.
  void build_rows(const MatIn& M, const VecIn& h, const MatIn& J_left, const MatIn& R_left, const MatIn& J_right,
                  const MatIn& R_right, const Mask& mask) {
    build(M, h, J_left, R_left, J_right, R_right, J_rows_.topRows(k_), w_rows_.head(k_), rhs_rows_.head(k_),
          q_.tail(na_), v_.tail(na_), mask);
  }

  // One attempt: warm-started from the previous solution (warm) or from the equality-constrained guess.
  Attempt solve(bool warm) {
    const auto t0 = std::chrono::steady_clock::now();
    if (!qp_) {
      qp_.emplace(n_, nb_, n_in_, true);  // proxsuite's own choice of factorisation (PrimalLDLT: no faster)
      auto& s = qp_->settings;
      s.eps_abs = eps_abs_;
      s.eps_rel = 0.0;
      s.max_iter = max_iter_;
      s.verbose = false;
      s.eps_primal_inf = eps_primal_inf_;
      s.default_rho = rho_;
      s.initial_guess = pq::InitialGuessStatus::EQUALITY_CONSTRAINED_INITIAL_GUESS;
      qp_->init(H_, g_, A_, b_, C_, l_, u_, l_box_, u_box_);
    } else {
      if (!warm) qp_->settings.initial_guess = pq::InitialGuessStatus::EQUALITY_CONSTRAINED_INITIAL_GUESS;
      qp_->update(H_, g_, A_, b_, C_, l_, u_, l_box_, u_box_, false, std::nullopt, mu_eq_, mu_in_);
    }
    qp_->solve();
    // warm starts are asked for explicitly, once there is a previous result (as ProxsuiteSolver does)
    qp_->settings.initial_guess = pq::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    const auto t1 = std::chrono::steady_clock::now();

    Attempt a;
    const auto& res = qp_->results;
    a.status = status_name(res.info.status);
    a.iterations = static_cast<int>(res.info.iter);
    a.solve_s = std::chrono::duration<double>(t1 - t0).count();
    x_ = res.x;
    a.eom_residual = residual_if_acceptable(res.info.status == pq::QPSolverOutput::PROXQP_SOLVED);
    a.accepted = !std::isnan(a.eom_residual);
    a.qdd = x_.head(nv_);
    a.f = Eigen::Map<const RowMat>(x_.data() + nv_, nc_, 3);
    a.tau = tau_.cwiseMin(tau_max_).cwiseMax(-tau_max_);
    a.torque_violation = a.accepted ? std::max(0.0, (tau_.cwiseAbs() - tau_max_).maxCoeff()) : 0.0;
    a.friction_violation = a.accepted ? friction_violation() : 0.0;
    return a;
  }

  void reset() { qp_.reset(); }

  // The contact points' Jacobians (3 nc, nv) of the last build (a copy; for tests).
  RowMat contact_jacobian() const { return Jc_; }

  // The QP data of the last build, as (H, g, A, b, C, l, u, l_box, u_box) (copies; for tests).
  py::tuple problem() const { return py::make_tuple(H_, g_, A_, b_, C_, l_, u_, l_box_, u_box_); }

  Index n() const { return n_; }
  Index n_eq() const { return nb_; }
  Index n_in() const { return n_in_; }

 private:
  struct Rows {
    Eigen::Block<RowMat, Eigen::Dynamic, Eigen::Dynamic, true> J;
    Eigen::VectorBlock<Vec> rhs, w;
  };

  // The next m rows of the task-row buffer (grown as needed).
  Rows grow(Index m) {
    if (k_ + m > J_rows_.rows()) {
      const Index cap = std::max<Index>(2 * (k_ + m), 64);
      J_rows_.conservativeResize(cap, nv_);
      rhs_rows_.conservativeResize(cap);
      w_rows_.conservativeResize(cap);
    }
    const Index k0 = k_;
    k_ += m;
    return Rows{J_rows_.middleRows(k0, m), rhs_rows_.segment(k0, m), w_rows_.segment(k0, m)};
  }

  void set_contact_bounds(const Mask& mask) {
    for (Index k = 0; k < nc_; ++k) {
      const Index j = nv_ + 3 * k;
      if (mask[k]) {
        l_box_.segment(j, 3) << -kInf, -kInf, fz_min_;
        u_box_.segment(j, 3) << kInf, kInf, fz_max_;
      } else {
        l_box_.segment(j, 3).setZero();
        u_box_.segment(j, 3).setZero();
      }
      u_.segment(k * nf_, nf_).setConstant(mask[k] ? 0.0 : kInf);
    }
    for (Index foot = 0; foot < nc_ / ppf_; ++foot) {
      const bool on = mask.segment(foot * ppf_, ppf_).any();
      l_.segment(n_friction_ + foot * ppf_, ppf_).setConstant(on ? 0.0 : -kInf);
    }
    mask_ = mask;
  }

  // H[:cols, :cols] (lower triangle) += scale w_r R_r^T R_r for every row R_r of R (w_r = 1 without w), over the
  // row's nonzero entries only. The rows are sparse: a posture row has one entry, a foot row the base and one leg,
  // a torque row of E the joints its joint couples to in M and, for a leg, that foot's forces; dense products
  // would spend ~10x the multiplications on zeros (measured: the build took longer than the solve).
  template <class Rows>
  void add_gram(const Rows& R, const VecIn* w, double scale, Index cols) {
    nz_index_.resize(cols);
    nz_value_.resize(cols);
    for (Index r = 0; r < R.rows(); ++r) {
      const double wr = w ? scale * (*w)[r] : scale;
      if (wr == 0.0) continue;
      Index m = 0;
      for (Index c = 0; c < cols; ++c) {
        const double value = R(r, c);
        if (value != 0.0) {
          nz_index_[m] = c;
          nz_value_[m++] = value;
        }
      }
      for (Index a = 0; a < m; ++a) {
        const double va = wr * nz_value_[a];
        double* column = H_.col(nz_index_[a]).data();
        for (Index b = a; b < m; ++b) column[nz_index_[b]] += va * nz_value_[b];  // row >= column: lower
      }
    }
  }

  // Point k of the foot: v_k = v_sole + w x r_k = (J_lin - [r_k]x J_ang) qdot, with r_k = R lever_arm_k in world
  // axes (the points and the sole frame are on the same link).
  void point_jacobians(Index foot, const MatIn& J_sole, const MatIn& R) {
    for (Index i = 0; i < ppf_; ++i) {
      const Index k = foot * ppf_ + i;
      const Eigen::Vector3d r = R * lever_arms_.row(k).transpose();
      auto Jk = Jc_.middleRows(3 * k, 3);
      Jk.row(0) = J_sole.row(0) + r.z() * J_sole.row(4) - r.y() * J_sole.row(5);
      Jk.row(1) = J_sole.row(1) + r.x() * J_sole.row(5) - r.z() * J_sole.row(3);
      Jk.row(2) = J_sole.row(2) + r.y() * J_sole.row(3) - r.x() * J_sole.row(4);
    }
  }

  // |qdd| <= qdd_max, and constant acceleration over the horizon T keeps q inside the (margined) limits.
  void joint_acceleration_bounds(const VecIn& qj, const VecIn& vj) {
    const double T = horizon_, m = qdd_max_;
    for (Index i = 0; i < na_; ++i) {
      const double shift = 2.0 * (qj[i] + vj[i] * T) / (T * T);
      const double a = std::min(std::max(limit_lo_[i] - shift, -m), m);
      const double b = std::min(std::max(limit_hi_[i] - shift, -m), m);
      l_box_[nb_ + i] = std::min(a, b);  // beyond a limit already: keep the box non-empty
      u_box_[nb_ + i] = std::max(a, b);
    }
  }

  // The full EoM residual (inf-norm) on [qdd; tau; f] if x_ is acceptable, else NaN; sets tau_.
  double residual_if_acceptable(bool solved) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    if (!solved || !x_.allFinite() || x_.head(nv_).cwiseAbs().maxCoeff() > qdd_runaway_) return nan;
    const auto qdd = x_.head(nv_);
    const auto f = x_.tail(3 * nc_);
    tau_.noalias() = C_.bottomRows(na_) * x_;
    tau_ += h_.tail(na_);
    Vec r = M_ * qdd + h_;
    r.noalias() -= Jc_.transpose() * f;
    r.tail(na_) -= tau_;
    const double eom = r.cwiseAbs().maxCoeff();
    if (eom > eom_tol_) return nan;
    const double tol = bound_tol_;
    const Vec Cx = C_ * x_;
    const bool inside = (Cx.array() <= u_.array() + tol).all() && (Cx.array() >= l_.array() - tol).all() &&
                        (x_.array() <= u_box_.array() + tol).all() && (x_.array() >= l_box_.array() - tol).all();
    return inside ? eom : nan;
  }

  // Largest violation of the true Coulomb cone |f_t| <= mu fz and of fz >= 0 over active points, and the largest
  // force component on an inactive point (as FootContacts.friction_violation).
  double friction_violation() const {
    double worst = 0.0;
    for (Index k = 0; k < nc_; ++k) {
      const double fx = x_[nv_ + 3 * k], fy = x_[nv_ + 3 * k + 1], fz = x_[nv_ + 3 * k + 2];
      if (mask_[k]) {
        worst = std::max(worst, std::max(std::hypot(fx, fy) - mu_ * fz, -fz));
      } else {
        worst = std::max({worst, std::abs(fx), std::abs(fy), std::abs(fz)});
      }
    }
    return worst;
  }

  Index nv_, na_, nb_, nc_, nf_, ppf_, n_, n_friction_ = 0, n_in_ = 0;
  double mu_, fz_min_, fz_max_, reg_tau_, qdd_max_, horizon_, eom_tol_, bound_tol_, qdd_runaway_;
  double eps_abs_, eps_primal_inf_;
  int max_iter_;
  double mu_in_, mu_eq_, rho_;
  RowMat lever_arms_;
  Vec tau_max_, reg_diag_, limit_lo_, limit_hi_;
  Mat H_, A_, C_, M_, Jc_;
  Vec g_, b_, l_, u_, l_box_, u_box_, h_, x_, tau_, wrhs_, nz_value_;
  Eigen::Matrix<Index, Eigen::Dynamic, 1> nz_index_;
  Mask mask_;
  RowMat J_rows_;
  Vec rhs_rows_, w_rows_, q_, v_;
  Index k_ = 0;
  std::optional<pq::dense::QP<double>> qp_;
};

PYBIND11_MODULE(_wbc_qp, m) {
  m.doc() = "The whole-body QP's build, proxsuite solve and acceptance check, compiled (see controllers/qp.py).";
  py::class_<Attempt>(m, "Attempt")
      .def_readonly("accepted", &Attempt::accepted)
      .def_readonly("status", &Attempt::status)
      .def_readonly("iterations", &Attempt::iterations)
      .def_readonly("solve_s", &Attempt::solve_s)
      .def_readonly("eom_residual", &Attempt::eom_residual)
      .def_readonly("friction_violation", &Attempt::friction_violation)
      .def_readonly("torque_violation", &Attempt::torque_violation)
      .def_readonly("qdd", &Attempt::qdd)
      .def_readonly("tau", &Attempt::tau)
      .def_readonly("f", &Attempt::f);
  py::class_<WbcQPCore>(m, "WbcQPCore")
      .def(py::init<int, int, const RowMat&, const RowMat&, int, const RowMat&, const Vec&, const Vec&, const Vec&,
                    double, double,
                    double, double, double, double, double, double, double, double, double, double, double,
                    double, int, double, double, double>(),
           py::arg("nv"), py::arg("na"), py::arg("pyramid"), py::arg("cop_rows"), py::arg("points_per_foot"),
           py::arg("lever_arms"), py::arg("tau_max"), py::arg("q_lower"), py::arg("q_upper"), py::arg("mu"), py::arg("fz_min"),
           py::arg("fz_max"), py::arg("reg_qdd"), py::arg("reg_tau"), py::arg("reg_f"), py::arg("qdd_max"),
           py::arg("limit_horizon_s"), py::arg("limit_margin_rad"), py::arg("eom_tol"), py::arg("bound_tol"),
           py::arg("qdd_runaway"), py::arg("eps_abs"), py::arg("eps_primal_inf"), py::arg("max_iter"),
           py::arg("mu_in"), py::arg("mu_eq"), py::arg("rho"))
      .def("contact_jacobian", &WbcQPCore::contact_jacobian)
      .def("clear_rows", &WbcQPCore::clear_rows, py::arg("q"), py::arg("v"))
      .def("add_rows", &WbcQPCore::add_rows, py::arg("J"), py::arg("rhs"), py::arg("w"))
      .def("add_com", &WbcQPCore::add_com, py::arg("c"), py::arg("c_dot"), py::arg("drift"), py::arg("Jcom"),
           py::arg("ref"), py::arg("vel_ref"), py::arg("acc_ref"), py::arg("kp"), py::arg("kd"), py::arg("w"))
      .def("add_frame", &WbcQPCore::add_frame, py::arg("p"), py::arg("R"), py::arg("J"), py::arg("drift"),
           py::arg("p_ref"), py::arg("R_ref"), py::arg("vel_ref"), py::arg("acc_ref"), py::arg("kp"), py::arg("kd"),
           py::arg("w"))
      .def("add_orientation", &WbcQPCore::add_orientation, py::arg("R"), py::arg("J"), py::arg("drift"),
           py::arg("R_ref"), py::arg("vel_ref"), py::arg("acc_ref"), py::arg("kp"), py::arg("kd"), py::arg("w"))
      .def("add_posture", &WbcQPCore::add_posture, py::arg("ref"), py::arg("vel_ref"), py::arg("acc_ref"),
           py::arg("kp"), py::arg("kd"), py::arg("w"))
      .def("rows", &WbcQPCore::rows)
      .def("build_rows", &WbcQPCore::build_rows, py::arg("M"), py::arg("h"), py::arg("J_left"), py::arg("R_left"),
           py::arg("J_right"), py::arg("R_right"), py::arg("mask"))
      .def("solve", &WbcQPCore::solve, py::arg("warm"))
      .def("reset", &WbcQPCore::reset)
      .def("problem", &WbcQPCore::problem)
      .def_property_readonly("n", &WbcQPCore::n)
      .def_property_readonly("n_eq", &WbcQPCore::n_eq)
      .def_property_readonly("n_in", &WbcQPCore::n_in);
}
