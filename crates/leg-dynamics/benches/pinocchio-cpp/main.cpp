// Times Pinocchio's C++ core on the A1 front-right leg (nominal numbers, foot merged into the
// calf), for comparison with `cargo bench -p leg-dynamics`. Built and run by run.sh.
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/regressor.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <random>
#include <vector>

using namespace pinocchio;

static Inertia urdf_inertia(double m, Eigen::Vector3d c, double ixx, double ixy, double ixz,
                            double iyy, double iyz, double izz) {
  Eigen::Matrix3d i;
  i << ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz;
  return Inertia(m, c, i);
}

static Model a1_front_right_leg() {
  Model model;
  auto place = [](double x, double y, double z) {
    return SE3(Eigen::Matrix3d::Identity(), Eigen::Vector3d(x, y, z));
  };
  JointIndex hip = model.addJoint(0, JointModelRX(), place(0.1805, -0.047, 0), "FR_hip_joint");
  model.appendBodyToJoint(hip, urdf_inertia(0.696, {-0.003311, -0.000635, 3.1e-05}, 4.69246e-4,
                                            9.409e-6, -3.42e-7, 8.0749e-4, 4.66e-7, 5.52929e-4));
  JointIndex thigh = model.addJoint(hip, JointModelRY(), place(0, -0.0838, 0), "FR_thigh_joint");
  model.appendBodyToJoint(thigh,
                          urdf_inertia(1.013, {-0.003237, 0.022327, -0.027326}, 5.529065e-3,
                                       -4.825e-6, 3.43869e-4, 5.139339e-3, -2.2448e-5, 1.367788e-3));
  JointIndex calf = model.addJoint(thigh, JointModelRY(), place(0, 0, -0.2), "FR_calf_joint");
  model.appendBodyToJoint(calf, urdf_inertia(0.166, {0.006435, 0, -0.107388}, 2.997972e-3, 0,
                                             -1.41163e-4, 3.014022e-3, 0, 3.2426e-5));
  // The foot, rigidly fixed 0.2 m below the calf joint.
  model.appendBodyToJoint(calf, urdf_inertia(0.06, {0, 0, 0}, 9.6e-6, 0, 0, 9.6e-6, 0, 9.6e-6),
                          place(0, 0, -0.2));
  return model;
}

// Median over batches of the time per call, in microseconds.
template <class F>
static double median_us(F&& f, int batches = 101, int calls = 20000) {
  std::vector<double> per_call;
  for (int b = 0; b < batches; ++b) {
    auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < calls; ++k) f(k);
    auto t1 = std::chrono::steady_clock::now();
    per_call.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count() / calls);
  }
  std::nth_element(per_call.begin(), per_call.begin() + batches / 2, per_call.end());
  return per_call[batches / 2];
}

int main() {
  Model model = a1_front_right_leg();
  Data data(model);
  constexpr int N = 64;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Eigen::VectorXd> qs, vs, as;
  for (int k = 0; k < N; ++k) {
    qs.push_back(Eigen::Vector3d(0.7 * u(rng), 1.5 + 2.0 * u(rng), -1.8 + 0.8 * u(rng)));
    vs.push_back(Eigen::Vector3d(5 * u(rng), 5 * u(rng), 5 * u(rng)));
    as.push_back(Eigen::Vector3d(30 * u(rng), 30 * u(rng), 30 * u(rng)));
  }
  double sink = 0;
  const double rnea_us = median_us([&](int k) {
    sink += rnea(model, data, qs[k % N], vs[k % N], as[k % N])[0];
  });
  const double crba_us = median_us([&](int k) { sink += crba(model, data, qs[k % N])(0, 1); });
  const double reg_us = median_us([&](int k) {
    sink += computeJointTorqueRegressor(model, data, qs[k % N], vs[k % N], as[k % N])(0, 3);
  });
  const double ke_us = median_us([&](int k) {
    sink += computeKineticEnergyRegressor(model, data, qs[k % N], vs[k % N])(0, 1);
  });
  const double pe_us = median_us([&](int k) {
    sink += computePotentialEnergyRegressor(model, data, qs[k % N])(0, 1);
  });
  const double aba_us = median_us([&](int k) {
    sink += aba(model, data, qs[k % N], vs[k % N], as[k % N])[0];
  });
  std::printf("pinocchio C++ (median of batches, us per call)\n");
  std::printf("rnea                       %.4f\n", rnea_us);
  std::printf("crba                       %.4f\n", crba_us);
  std::printf("torque_regressor           %.4f\n", reg_us);
  std::printf("kinetic_energy_regressor   %.4f\n", ke_us);
  std::printf("potential_energy_regressor %.4f\n", pe_us);
  std::printf("aba                        %.4f\n", aba_us);
  std::printf("(checksum %g)\n", sink);
  return 0;
}
