//! Property tests of the identities the controllers rely on, at random states within the joint
//! limits, for every leg and both inertial sets.

use leg_dynamics::{JointExtras, Leg, LegModel, Mat3, Vec3};
use proptest::prelude::*;

fn model_strategy() -> impl Strategy<Value = LegModel> {
    (0usize..4, any::<bool>()).prop_map(|(leg, nominal)| {
        let leg = Leg::ALL[leg];
        if nominal {
            LegModel::a1_nominal(leg)
        } else {
            LegModel::a1_true_2022(leg)
        }
    })
}

fn unit3() -> impl Strategy<Value = Vec3> {
    (0.0..1.0f64, 0.0..1.0f64, 0.0..1.0f64).prop_map(|(a, b, c)| Vec3::new(a, b, c))
}

fn vec3(r: f64) -> impl Strategy<Value = Vec3> {
    (-r..r, -r..r, -r..r).prop_map(|(a, b, c)| Vec3::new(a, b, c))
}

fn in_limits(model: &LegModel, u: &Vec3) -> Vec3 {
    let l = model.joint_limits();
    Vec3::from_fn(|i, _| l[i].0 + (l[i].1 - l[i].0) * u[i])
}

/// |a - b| <= tol * scale, with a readable failure.
fn close(what: &str, a: &Vec3, b: &Vec3, tol: f64, scale: f64) -> Result<(), TestCaseError> {
    let err = (a - b).amax();
    prop_assert!(
        err <= tol * scale.max(1e-12),
        "{what}: {a:?} vs {b:?}, error {err:e}, scale {scale:e}"
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn link_transforms_compose_to_the_frame_poses(model in model_strategy(), u in unit3()) {
        let q = in_limits(&model, &u);
        let mut rotation = Mat3::identity();
        let mut translation = Vec3::zeros();
        for (edge, pose) in model.link_transforms(&q).iter().zip(model.frame_poses(&q)) {
            translation += rotation * edge.translation;
            rotation *= edge.rotation;
            close("origin", &translation, &pose.translation, 1e-14, 1.0)?;
            prop_assert!((rotation - pose.rotation).amax() <= 1e-14);
        }
        close("foot", &translation, &model.foot_position(&q), 1e-14, 1.0)?;
    }

    #[test]
    fn momentum_regressor_gives_mass_matrix_times_w(
        model in model_strategy(), u in unit3(), w in vec3(10.0),
    ) {
        let q = in_limits(&model, &u);
        let mw = model.mass_matrix(&q) * w;
        let scale = mw.amax() + 1e-3 * w.amax();
        close("full10", &(model.phi_p_full10(&q, &w) * model.params_full10()), &mw, 1e-12, scale)?;
        // The paper's set describes the model with diagonal inertia about each origin.
        let diag = model.diagonalized().unwrap();
        let mw_diag = diag.mass_matrix(&q) * w;
        close("paper7", &(diag.phi_p_paper7(&q, &w) * model.params_paper7()), &mw_diag, 1e-12, scale)?;
        close("momentum", &model.momentum(&q, &w), &mw, 1e-12, scale)?;
    }

    #[test]
    fn controller_regressor_gives_dynamics(
        model in model_strategy(), u in unit3(), dq in vec3(10.0), v in vec3(10.0), a in vec3(50.0),
    ) {
        let q = in_limits(&model, &u);
        let theta = model.params_full10();
        let tau = model.inverse_dynamics(&q, &dq, &a);
        close("Y_c(q,dq,dq,a) = ID", &(model.y_c_full10(&q, &dq, &dq, &a) * theta), &tau, 1e-11, tau.amax())?;
        close("torque regressor = ID", &(model.torque_regressor_full10(&q, &dq, &a) * theta), &tau, 1e-11, tau.amax())?;
        let expected = model.mass_matrix(&q) * a + model.coriolis_matrix(&q, &dq) * v + model.gravity(&q);
        close("Y_c(q,dq,v,a)", &(model.y_c_full10(&q, &dq, &v, &a) * theta), &expected, 1e-11, expected.amax())?;
        let diag = model.diagonalized().unwrap();
        let expected = diag.mass_matrix(&q) * a + diag.coriolis_matrix(&q, &dq) * v + diag.gravity(&q);
        close("paper7 Y_c", &(diag.y_c_paper7(&q, &dq, &v, &a) * model.params_paper7()), &expected, 1e-11, expected.amax())?;
        let tau_diag = diag.inverse_dynamics(&q, &dq, &a);
        close("paper7 torque regressor", &(diag.torque_regressor_paper7(&q, &dq, &a) * model.params_paper7()), &tau_diag, 1e-11, tau_diag.amax())?;
    }

    #[test]
    fn mdot_minus_two_c_is_skew(
        model in model_strategy(), u in unit3(), dq in vec3(10.0), v in vec3(10.0),
    ) {
        let q = in_limits(&model, &u);
        let h = 1e-6;
        // dM/dt along dq by central differences (M is smooth in q).
        let mdot = (model.mass_matrix(&(q + dq * h)) - model.mass_matrix(&(q - dq * h))) / (2.0 * h);
        let c = model.coriolis_matrix(&q, &dq);
        let n = mdot - 2.0 * c;
        let scale = mdot.amax() * v.norm_squared() + 1e-9;
        let quad = (v.transpose() * n * v)[(0, 0)];
        prop_assert!(quad.abs() <= 1e-7 * scale, "v^T (Mdot - 2C) v = {quad:e}, scale {scale:e}");
        // Christoffel consistency: Mdot = C + C^T, which makes N skew for every v.
        let err = (mdot - c - c.transpose()).amax();
        prop_assert!(err <= 1e-7 * (mdot.amax() + 1e-9), "Mdot - C - C^T = {err:e}");
    }

    #[test]
    fn phi_h_is_lagrangian_gradient(
        model in model_strategy(), u in unit3(), dq in vec3(10.0),
    ) {
        let q = in_limits(&model, &u);
        let lagrangian = |q: &Vec3| model.kinetic_energy(q, &dq) - model.potential_energy(q);
        let h = 1e-6;
        let fd = Vec3::from_fn(|j, _| {
            let e = Vec3::ith(j, h);
            (lagrangian(&(q + e)) - lagrangian(&(q - e))) / (2.0 * h)
        });
        let ours = model.phi_h_full10(&q, &dq) * model.params_full10();
        close("Phi_h theta = dL/dq", &ours, &fd, 1e-7, fd.amax() + 1.0)?;
        let diag = model.diagonalized().unwrap();
        let lagr_diag = |q: &Vec3| diag.kinetic_energy(q, &dq) - diag.potential_energy(q);
        let fd = Vec3::from_fn(|j, _| {
            let e = Vec3::ith(j, h);
            (lagr_diag(&(q + e)) - lagr_diag(&(q - e))) / (2.0 * h)
        });
        close("paper7", &(diag.phi_h_paper7(&q, &dq) * model.params_paper7()), &fd, 1e-7, fd.amax() + 1.0)?;
    }

    #[test]
    fn energy_regressors_give_energies(model in model_strategy(), u in unit3(), dq in vec3(10.0)) {
        let q = in_limits(&model, &u);
        let theta = model.params_full10();
        let k = model.kinetic_energy(&q, &dq);
        prop_assert!((model.phi_k_full10(&q, &dq).dot(&theta) - k).abs() <= 1e-12 * (k + 1e-6));
        let p = model.potential_energy(&q);
        prop_assert!((model.phi_u_full10(&q).dot(&theta) - p).abs() <= 1e-12 * (p.abs() + 1.0));
        let diag = model.diagonalized().unwrap();
        let theta7 = model.params_paper7();
        let k = diag.kinetic_energy(&q, &dq);
        prop_assert!((diag.phi_k_paper7(&q, &dq).dot(&theta7) - k).abs() <= 1e-12 * (k + 1e-6));
        prop_assert!((diag.phi_u_paper7(&q).dot(&theta7) - diag.potential_energy(&q)).abs() <= 1e-12);
        // K = dq^T M dq / 2.
        let m = model.mass_matrix(&q);
        prop_assert!((model.kinetic_energy(&q, &dq) - 0.5 * dq.dot(&(m * dq))).abs() <= 1e-12 * (1.0 + dq.norm_squared()));
    }

    #[test]
    fn tick_set_equals_individual_regressors(
        model in model_strategy(), u in unit3(), dq in vec3(10.0), s in vec3(1.0), v in vec3(10.0), a in vec3(50.0),
    ) {
        let q = in_limits(&model, &u);
        let t = model.tick_regressors_paper7(&q, &dq, &s, &v, &a);
        prop_assert_eq!(t.phi_p_dq, model.phi_p_paper7(&q, &dq));
        prop_assert_eq!(t.phi_p_s, model.phi_p_paper7(&q, &s));
        prop_assert_eq!(t.phi_h, model.phi_h_paper7(&q, &dq));
        prop_assert_eq!(t.y_c, model.y_c_paper7(&q, &dq, &v, &a));
        let t = model.tick_regressors_full10(&q, &dq, &s, &v, &a);
        prop_assert_eq!(t.phi_p_dq, model.phi_p_full10(&q, &dq));
        prop_assert_eq!(t.phi_p_s, model.phi_p_full10(&q, &s));
        prop_assert_eq!(t.phi_h, model.phi_h_full10(&q, &dq));
        prop_assert_eq!(t.y_c, model.y_c_full10(&q, &dq, &v, &a));
    }

    #[test]
    fn momentum_tick_equals_individual_regressors_and_folds_lambda_s(
        model in model_strategy(), u in unit3(), dq in vec3(10.0), s in vec3(1.0), v in vec3(10.0), a in vec3(50.0),
        lambda in 0.1f64..50.0,
    ) {
        let q = in_limits(&model, &u);
        let t = model.momentum_tick_paper7(&q, &dq, &v, &a);
        prop_assert_eq!(t.phi_p_dq, model.phi_p_paper7(&q, &dq));
        prop_assert_eq!(t.phi_h, model.phi_h_paper7(&q, &dq));
        prop_assert_eq!(t.y_c, model.y_c_paper7(&q, &dq, &v, &a));
        let t = model.momentum_tick_full10(&q, &dq, &v, &a);
        prop_assert_eq!(t.phi_p_dq, model.phi_p_full10(&q, &dq));
        prop_assert_eq!(t.phi_h, model.phi_h_full10(&q, &dq));
        prop_assert_eq!(t.y_c, model.y_c_full10(&q, &dq, &v, &a));
        // Y_c(q, dq, v, a) - lambda Phi_p(q, s) = Y_c(q, dq, v, a - lambda s).
        let folded = model.y_c_full10(&q, &dq, &v, &(a - lambda * s));
        let split = model.y_c_full10(&q, &dq, &v, &a) - lambda * model.phi_p_full10(&q, &s);
        let scale = 1.0 + split.amax();
        prop_assert!((folded - split).amax() <= 1e-12 * scale, "{}", (folded - split).amax());
    }

    #[test]
    fn forward_dynamics_inverts_inverse_dynamics(
        model in model_strategy(), u in unit3(), dq in vec3(10.0), tau in vec3(30.0),
        arm in unit3(), visc in unit3(), coul in unit3(),
    ) {
        let q = in_limits(&model, &u);
        let extras = JointExtras {
            armature: arm * 0.02,
            viscous: visc * 0.1,
            coulomb: coul * 0.5,
            coulomb_smoothing: 0.05,
        };
        let ddq = model.forward_dynamics(&q, &dq, &tau, &extras);
        let rebuilt = model.inverse_dynamics(&q, &dq, &ddq)
            + extras.armature.component_mul(&ddq)
            + extras.friction_torque(&dq);
        close("tau", &rebuilt, &tau, 1e-10, tau.amax() + 1.0)?;
    }

    #[test]
    fn foot_jacobian_is_derivative_of_foot_position(model in model_strategy(), u in unit3()) {
        let q = in_limits(&model, &u);
        let h = 1e-6;
        let fd = Mat3::from_fn(|r, j| {
            let e = Vec3::ith(j, h);
            (model.foot_position(&(q + e))[r] - model.foot_position(&(q - e))[r]) / (2.0 * h)
        });
        let err = (model.foot_jacobian(&q) - fd).amax();
        prop_assert!(err <= 1e-8, "foot Jacobian vs finite differences: {err:e}");
    }
}

/// One RK4 step of the rigid-body leg under torque `tau(t)`.
fn rk4(
    model: &LegModel,
    q: &Vec3,
    dq: &Vec3,
    t: f64,
    dt: f64,
    tau: &dyn Fn(f64) -> Vec3,
) -> (Vec3, Vec3) {
    let f = |q: &Vec3, dq: &Vec3, t: f64| {
        (
            *dq,
            model.forward_dynamics(q, dq, &tau(t), &JointExtras::NONE),
        )
    };
    let (k1q, k1v) = f(q, dq, t);
    let (k2q, k2v) = f(
        &(q + k1q * (dt / 2.0)),
        &(dq + k1v * (dt / 2.0)),
        t + dt / 2.0,
    );
    let (k3q, k3v) = f(
        &(q + k2q * (dt / 2.0)),
        &(dq + k2v * (dt / 2.0)),
        t + dt / 2.0,
    );
    let (k4q, k4v) = f(&(q + k3q * dt), &(dq + k3v * dt), t + dt);
    (
        q + (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0),
        dq + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0),
    )
}

fn simulate(
    model: &LegModel,
    q0: Vec3,
    dq0: Vec3,
    dt: f64,
    steps: usize,
    tau: &dyn Fn(f64) -> Vec3,
) -> Vec<(Vec3, Vec3)> {
    let mut out = Vec::with_capacity(steps + 1);
    let (mut q, mut dq) = (q0, dq0);
    out.push((q, dq));
    for k in 0..steps {
        (q, dq) = rk4(model, &q, &dq, k as f64 * dt, dt, tau);
        out.push((q, dq));
    }
    out
}

#[test]
fn momentum_rate_equals_phi_h_theta_plus_torque_along_trajectories() {
    let dt = 1e-4;
    // Torques of the order of the leg's own gravity load keep velocities realistic.
    let tau = |t: f64| {
        Vec3::new(
            0.5 * (7.0 * t).sin(),
            1.0 * (3.0 * t).cos(),
            -0.3 + 0.4 * (11.0 * t).sin(),
        )
    };
    for leg in Leg::ALL {
        for model in [LegModel::a1_nominal(leg), LegModel::a1_true_2022(leg)] {
            let diag = model.diagonalized().unwrap();
            let traj = simulate(
                &diag,
                Vec3::new(0.2, 0.7, -1.6),
                Vec3::new(-1.0, 2.0, 3.0),
                dt,
                3000,
                &tau,
            );
            let (theta10, theta7) = (diag.params_full10(), model.params_paper7());
            let mut worst: f64 = 0.0;
            for k in (2..traj.len() - 2).step_by(37) {
                let p = |i: usize| diag.phi_p_paper7(&traj[i].0, &traj[i].1) * theta7;
                // Fourth-order central difference.
                let pdot_fd = (p(k - 2) - p(k + 2) + (p(k + 1) - p(k - 1)) * 8.0) / (12.0 * dt);
                let (q, dq) = traj[k];
                let model_rate = diag.phi_h_paper7(&q, &dq) * theta7 + tau(k as f64 * dt);
                let model_rate10 = diag.phi_h_full10(&q, &dq) * theta10 + tau(k as f64 * dt);
                worst = worst.max((pdot_fd - model_rate).amax() / (model_rate.amax() + 1.0));
                worst = worst.max((pdot_fd - model_rate10).amax() / (model_rate.amax() + 1.0));
            }
            assert!(
                worst < 1e-7,
                "{leg}: pdot vs Phi_h theta + u, worst relative error {worst:e}"
            );
        }
    }
}

#[test]
fn energy_is_conserved_in_free_motion() {
    let dt = 1e-4;
    let zero = |_t: f64| Vec3::zeros();
    for leg in Leg::ALL {
        let model = LegModel::a1_true_2022(leg);
        let traj = simulate(
            &model,
            Vec3::new(0.3, 0.5, -1.2),
            Vec3::new(4.0, -6.0, 8.0),
            dt,
            5000,
            &zero,
        );
        let energy =
            |(q, dq): &(Vec3, Vec3)| model.kinetic_energy(q, dq) + model.potential_energy(q);
        let e0 = energy(&traj[0]);
        let k0 = model.kinetic_energy(&traj[0].0, &traj[0].1);
        let drift = traj
            .iter()
            .map(|s| (energy(s) - e0).abs())
            .fold(0.0, f64::max);
        assert!(
            drift < 1e-7 * k0,
            "{leg}: energy drift {drift:e} J over 0.5 s (K0 = {k0} J)"
        );
        // The motion must actually exchange kinetic and potential energy for this to mean much.
        let k_end = model.kinetic_energy(&traj[5000].0, &traj[5000].1);
        assert!(
            (k_end - k0).abs() > 1e-3 * k0,
            "{leg}: no energy exchange ({k0} -> {k_end})"
        );
    }
}
