// Quadcopter rigid body (paper eq. 11) with the Mellinger velocity controller (benchmark spec
// §1–2), written once as templates on the scalar type: `double` for the simulated real system
// f_R and a forward-mode dual number for the nominal model f_A's Jacobians.
//
// State x ∈ R^18 = [p_W (3), R_WB (9, row-major), v_W (3), ω_B (3)]: position and velocity in
// the world frame (z up), R maps body to world, ω is the body angular rate. Input u = v_cmd,W
// (m/s), yaw-rate command 0.
#pragma once

#include <Eigen/Core>
#include <cmath>

#include "hygipo/autodiff_model.hpp"

namespace hygipo::quad {

namespace layout {
constexpr int kPosition = 0;     // p, 3
constexpr int kRotation = 3;     // R row-major, 9
constexpr int kVelocity = 12;    // v, 3
constexpr int kAngularRate = 15; // ω, 3
constexpr int kStateDim = 18;
constexpr int kInputDim = 3;
}  // namespace layout

/// Rigid-body parameters (SI). Inertia is diagonal in the body frame.
struct BodyParams {
  double mass = 0.027;                                      ///< kg
  Eigen::Vector3d inertia{1.4e-5, 1.4e-5, 2.17e-5};         ///< kg m², diag(J)
  double gravity = 9.81;                                    ///< m/s²
};

/// Mellinger velocity controller (spec §2). Gains act on SI errors.
struct ControllerParams {
  double mass = 0.027;                                      ///< m_c, kg (nominal on f_A and f_R)
  Eigen::Vector3d kv{0.2, 0.2, 0.5};                        ///< N s/m
  Eigen::Vector3d kr{0.017, 0.017, 0.0054};                 ///< N m/rad
  Eigen::Vector3d kw{0.0025, 0.0025, 0.00054};              ///< N m s/rad
  double max_thrust_factor = 2.25;                          ///< F_max = factor · m_c g
  double min_vertical_force_factor = 0.1;                   ///< F_des,z ≥ factor · m_c g
  double command_limit = 2.0;                               ///< |v_cmd,i| ≤ limit, m/s
  /// Thrust-vector saturation when |F_des| > F_max. false (spec §2): F_des keeps its direction
  /// (the desired tilt) and F_T is clamped at F_max, so a large horizontal demand tilts the
  /// body until the clamped thrust no longer carries the weight. true: the vertical component
  /// is kept (up to F_max) and the horizontal one shortened to √(F_max² − F_z²), so the tilt
  /// is limited to what the thrust limit allows while holding F_z.
  bool vertical_first = false;
};

struct QuadParams {
  BodyParams body;
  ControllerParams controller;
  double dt = 0.005;  ///< s, one RK4 step with the controller output held (ZOH)
  /// Throws InputError naming the violated rule.
  void validate() const;
};

template <class T>
using Vec3 = Eigen::Matrix<T, 3, 1>;
template <class T>
using Mat3 = Eigen::Matrix<T, 3, 3>;

template <class T>
Vec3<T> cross(const Vec3<T>& a, const Vec3<T>& b) {
  return Vec3<T>(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]);
}

/// Rotation R_WB from the 9 row-major state entries starting at x[kRotation].
template <class T, class V>
Mat3<T> rotation_of(const V& x) {
  Mat3<T> R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = x[layout::kRotation + 3 * i + j];
  return R;
}

/// Controller output held over one step: total thrust F_T (N, along body z) and body torque τ.
template <class T>
struct Wrench {
  T thrust;
  Vec3<T> torque;
};

/// The Mellinger law's set-point (spec §2 steps 0–3): collective thrust F_T [N] and desired
/// attitude R_d (body → world, yaw 0) at state x for command u [m/s].
template <class T>
struct AttitudeSetpoint {
  T thrust;
  Mat3<T> attitude;
};

template <class T>
AttitudeSetpoint<T> mellinger_setpoint(const ControllerParams& c, double gravity,
                                       const Eigen::Matrix<T, layout::kStateDim, 1>& x,
                                       const Eigen::Matrix<T, layout::kInputDim, 1>& u) {
  using std::sqrt;
  const Mat3<T> R = rotation_of<T>(x);
  const Vec3<T> v = x.template segment<3>(layout::kVelocity);
  const double mg = c.mass * gravity;

  Vec3<T> F_des;
  for (int i = 0; i < 3; ++i) {
    T cmd = u[i];
    if (value_of(cmd) > c.command_limit) cmd = T(c.command_limit);
    if (value_of(cmd) < -c.command_limit) cmd = T(-c.command_limit);
    F_des[i] = c.kv[i] * (cmd - v[i]);
  }
  F_des[2] += T(mg);
  if (value_of(F_des[2]) < c.min_vertical_force_factor * mg)
    F_des[2] = T(c.min_vertical_force_factor * mg);
  const double f_max = c.max_thrust_factor * mg;
  if (c.vertical_first && value_of(F_des.squaredNorm()) > f_max * f_max) {
    if (value_of(F_des[2]) >= f_max) {
      F_des = Vec3<T>(T(0.0), T(0.0), T(f_max));
    } else {
      // |F_h| ≤ √(F_max² − F_z²): F_des ends on the sphere |F| = F_max (F_h ≠ 0 here).
      const T horizontal_max = sqrt(T(f_max * f_max) - F_des[2] * F_des[2]);
      const T horizontal = sqrt(F_des[0] * F_des[0] + F_des[1] * F_des[1]);
      const T scale = horizontal_max / horizontal;
      F_des[0] *= scale;
      F_des[1] *= scale;
    }
  }

  const Vec3<T> z_body = R.col(2);
  AttitudeSetpoint<T> out;
  out.thrust = F_des.dot(z_body);
  if (value_of(out.thrust) < 0) out.thrust = T(0.0);
  if (value_of(out.thrust) > f_max) out.thrust = T(f_max);

  // Desired attitude with yaw 0: z_d along F_des (|F_des| ≥ F_des,z > 0, so the norm is safe),
  // y_d ⟂ (z_d, x_c) with x_c = e_x (z_d,z > 0, so z_d × x_c ≠ 0).
  const Vec3<T> z_d = F_des / sqrt(F_des.squaredNorm());
  const Vec3<T> x_c(T(1.0), T(0.0), T(0.0));
  Vec3<T> y_d = cross<T>(z_d, x_c);
  y_d /= sqrt(y_d.squaredNorm());
  const Vec3<T> x_d = cross<T>(y_d, z_d);
  out.attitude.col(0) = x_d;
  out.attitude.col(1) = y_d;
  out.attitude.col(2) = z_d;
  return out;
}

/// Mellinger law (spec §2) at state x with command u. Derivatives follow the active branch of
/// every clamp and max.
template <class T>
Wrench<T> mellinger(const ControllerParams& c, double gravity,
                    const Eigen::Matrix<T, layout::kStateDim, 1>& x,
                    const Eigen::Matrix<T, layout::kInputDim, 1>& u) {
  const AttitudeSetpoint<T> sp = mellinger_setpoint<T>(c, gravity, x, u);
  const Mat3<T> R = rotation_of<T>(x);
  const Vec3<T> w = x.template segment<3>(layout::kAngularRate);
  const Mat3<T>& R_d = sp.attitude;

  // e_R = ½ vee(R_dᵀR − RᵀR_d), vee(S) = (S_21, S_02, S_10).
  const Mat3<T> E = R_d.transpose() * R - R.transpose() * R_d;
  const Vec3<T> e_R(T(0.5) * E(2, 1), T(0.5) * E(0, 2), T(0.5) * E(1, 0));
  Wrench<T> out;
  out.thrust = sp.thrust;
  for (int i = 0; i < 3; ++i) out.torque[i] = -c.kr[i] * e_R[i] - c.kw[i] * w[i];
  return out;
}

/// Continuous rigid-body dynamics (eq. 11) under a held wrench.
template <class T>
Eigen::Matrix<T, layout::kStateDim, 1> rigid_body_derivative(
    const BodyParams& p, const Eigen::Matrix<T, layout::kStateDim, 1>& x, const Wrench<T>& wr) {
  const Mat3<T> R = rotation_of<T>(x);
  const Vec3<T> v = x.template segment<3>(layout::kVelocity);
  const Vec3<T> w = x.template segment<3>(layout::kAngularRate);
  Eigen::Matrix<T, layout::kStateDim, 1> dx;
  dx.template segment<3>(layout::kPosition) = v;
  // Ṙ = R ω^×.
  Mat3<T> W;
  W << T(0.0), -w[2], w[1], w[2], T(0.0), -w[0], -w[1], w[0], T(0.0);
  const Mat3<T> Rdot = R * W;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) dx[layout::kRotation + 3 * i + j] = Rdot(i, j);
  // v̇ = −g e3 + (F_T/m) R e3.
  const T a = wr.thrust / p.mass;
  for (int i = 0; i < 3; ++i) dx[layout::kVelocity + i] = a * R(i, 2);
  dx[layout::kVelocity + 2] -= T(p.gravity);
  // ω̇ = J⁻¹(τ − ω × Jω), J diagonal.
  const Vec3<T> Jw(p.inertia[0] * w[0], p.inertia[1] * w[1], p.inertia[2] * w[2]);
  const Vec3<T> gyro = cross<T>(w, Jw);
  for (int i = 0; i < 3; ++i)
    dx[layout::kAngularRate + i] = (wr.torque[i] - gyro[i]) / p.inertia[i];
  return dx;
}

/// The discrete map f: controller at the start of the step, wrench held, one classical RK4 step.
struct QuadDynamics {
  static constexpr int kStateDim = layout::kStateDim;
  static constexpr int kInputDim = layout::kInputDim;
  QuadParams params;

  template <class T>
  Eigen::Matrix<T, kStateDim, 1> step(const Eigen::Matrix<T, kStateDim, 1>& x,
                                      const Eigen::Matrix<T, kInputDim, 1>& u) const {
    const Wrench<T> wr = mellinger<T>(params.controller, params.body.gravity, x, u);
    const double h = params.dt;
    using V = Eigen::Matrix<T, kStateDim, 1>;
    const V k1 = rigid_body_derivative<T>(params.body, x, wr);
    const V k2 = rigid_body_derivative<T>(params.body, V(x + (0.5 * h) * k1), wr);
    const V k3 = rigid_body_derivative<T>(params.body, V(x + (0.5 * h) * k2), wr);
    const V k4 = rigid_body_derivative<T>(params.body, V(x + h * k3), wr);
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
  }
};

using QuadModel = AutoDiffModel<QuadDynamics>;

/// Hover at position p: R = I, v = ω = 0.
Eigen::Matrix<double, layout::kStateDim, 1> hover_state(const Eigen::Vector3d& p);

}  // namespace hygipo::quad
