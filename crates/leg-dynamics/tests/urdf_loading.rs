//! Loading legs from our assets and from Unitree's own A1 URDF, and the loader's errors.

mod common;

use leg_dynamics::{Leg, LegModel, ModelError, ParseLegError, Vec3};

const NOMINAL: &str = include_str!("../../../assets/urdf/a1_nominal.urdf");

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
        / scale
}

#[test]
fn assets_load_every_leg_with_documented_geometry() {
    for leg in Leg::ALL {
        for (model, calf_mass) in [
            (LegModel::a1_nominal(leg), 0.226),
            (LegModel::a1_true_2022(leg), 0.211),
        ] {
            assert_eq!(model.leg(), leg);
            let names: Vec<_> = model.joints().iter().map(|j| j.name.clone()).collect();
            assert_eq!(
                names,
                [
                    format!("{leg}_hip_joint"),
                    format!("{leg}_thigh_joint"),
                    format!("{leg}_calf_joint")
                ]
            );
            let hip = &model.joints()[0];
            assert_eq!(
                hip.origin_xyz,
                Vec3::new(0.1805 * leg.x_sign(), 0.047 * leg.y_sign(), 0.0)
            );
            assert_eq!(hip.axis, Vec3::x());
            assert_eq!(
                model.joints()[1].origin_xyz,
                Vec3::new(0.0, 0.0838 * leg.y_sign(), 0.0)
            );
            assert_eq!(model.joints()[2].axis, Vec3::y());
            assert_eq!(model.foot_offset(), Vec3::new(0.0, 0.0, -0.2));
            assert!(
                (model.bodies()[2].mass - calf_mass).abs() < 1e-12,
                "{leg}: calf + foot mass"
            );
            assert_eq!(
                model.joint_limits()[2],
                (-2.6965336943312392, -0.9162978572970231)
            );
            assert_eq!(model.velocity_limits(), Vec3::from_element(21.0));
            assert_eq!(model.effort_limits(), Vec3::from_element(33.5));
        }
    }
}

#[test]
fn left_legs_mirror_right_legs() {
    // Mirroring y maps the left leg at (-q_hip, q_thigh, q_calf) onto the right leg.
    let q = Vec3::new(0.3, 0.9, -1.4);
    let q_mirror = Vec3::new(-0.3, 0.9, -1.4);
    let flip = Vec3::new(-1.0, 1.0, 1.0);
    for (right, left) in [(Leg::FR, Leg::FL), (Leg::RR, Leg::RL)] {
        let (r, l) = (LegModel::a1_nominal(right), LegModel::a1_nominal(left));
        let g_r = r.gravity(&q);
        let g_l = l.gravity(&q_mirror).component_mul(&flip);
        assert!(
            (g_r - g_l).amax() < 1e-14,
            "{right}/{left}: gravity {g_r:?} vs {g_l:?}"
        );
        let foot_l = l.foot_position(&q_mirror);
        let foot_r = r.foot_position(&q);
        assert!((foot_r - Vec3::new(foot_l.x, -foot_l.y, foot_l.z)).amax() < 1e-15);
    }
}

#[test]
fn loads_unitree_a1_urdf_with_the_nominal_numbers() {
    let path = common::example_robot_data_a1();
    for leg in Leg::ALL {
        let unitree = LegModel::from_urdf_path(&path, leg)
            .unwrap_or_else(|e| panic!("loading {} for {leg}: {e}", path.display()));
        let ours = LegModel::a1_nominal(leg);
        // The foot inertia is written 9.600000000000001e-06 there: equal to rounding.
        let d = rel_diff(
            unitree.params_full10().as_slice(),
            ours.params_full10().as_slice(),
        );
        assert!(d < 1e-12, "{leg}: parameters differ by {d:e} (relative)");
        assert_eq!(unitree.joint_limits(), ours.joint_limits());
        assert_eq!(unitree.foot_offset(), ours.foot_offset());
        // The zero-mass shoulder collision link merged into the hip changes nothing.
        assert_eq!(unitree.bodies()[0].mass, 0.696);
    }
}

fn load_err(text: &str) -> ModelError {
    LegModel::from_urdf_str(text, Leg::FR).expect_err("broken URDF must be rejected")
}

#[test]
fn reports_missing_joint_by_name() {
    let text = NOMINAL.replace("\"FR_calf_joint\"", "\"FR_knee_joint\"");
    let err = load_err(&text);
    assert_eq!(
        err,
        ModelError::MissingJoint {
            name: "FR_calf_joint".into(),
            leg: Leg::FR
        }
    );
    assert!(err.to_string().contains("FR_calf_joint"));
    // Other legs are unaffected.
    assert!(LegModel::from_urdf_str(&text, Leg::RL).is_ok());
}

#[test]
fn reports_missing_foot_link() {
    let text = NOMINAL
        .replace("<child link=\"FR_foot\"/>", "<child link=\"FR_toe\"/>")
        .replace("<link name=\"FR_foot\">", "<link name=\"FR_toe\">");
    assert_eq!(load_err(&text), ModelError::MissingLink("FR_foot".into()));
}

#[test]
fn reports_non_revolute_joint() {
    let text = NOMINAL.replace(
        "<joint name=\"FR_thigh_joint\" type=\"revolute\">",
        "<joint name=\"FR_thigh_joint\" type=\"prismatic\">",
    );
    let err = load_err(&text);
    assert_eq!(
        err,
        ModelError::NotRevolute {
            name: "FR_thigh_joint".into(),
            found: "prismatic".into()
        }
    );
    assert!(err.to_string().contains("expected revolute"));
}

#[test]
fn reports_non_positive_mass_naming_the_link() {
    let text = NOMINAL.replacen("<mass value=\"0.166\"/>", "<mass value=\"-0.166\"/>", 1);
    match load_err(&text) {
        ModelError::NonPositiveMass { link, mass } => {
            assert_eq!(link, "FR_calf");
            assert_eq!(mass, -0.166);
        }
        other => panic!("expected NonPositiveMass, got {other:?}"),
    }
}

#[test]
fn reports_inertia_not_positive_definite_naming_the_link() {
    let text = NOMINAL.replacen("ixx=\"0.005529065\"", "ixx=\"-0.005529065\"", 1);
    match load_err(&text) {
        ModelError::InertiaNotPositiveDefinite {
            link,
            min_eigenvalue,
        } => {
            assert_eq!(link, "FR_thigh");
            assert!(min_eigenvalue < 0.0);
        }
        other => panic!("expected InertiaNotPositiveDefinite, got {other:?}"),
    }
}

#[test]
fn reports_parse_errors_with_the_path() {
    let dir = std::env::temp_dir().join(format!("leg-dynamics-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.urdf");
    std::fs::write(&path, "<robot name=\"x\"><link name=").unwrap();
    match LegModel::from_urdf_path(&path, Leg::FR) {
        Err(ModelError::UrdfParse { path: p, .. }) => assert_eq!(p, path.display().to_string()),
        other => panic!("expected UrdfParse, got {other:?}"),
    }
    let missing = dir.join("missing.urdf");
    let err = LegModel::from_urdf_path(&missing, Leg::FR).unwrap_err();
    assert!(err.to_string().contains("missing.urdf"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn parses_leg_names_case_insensitively() {
    assert_eq!("fr".parse::<Leg>().unwrap(), Leg::FR);
    assert_eq!("Rl".parse::<Leg>().unwrap(), Leg::RL);
    assert_eq!(Leg::RR.to_string(), "RR");
    let err = "XX".parse::<Leg>().unwrap_err();
    assert_eq!(err, ParseLegError { found: "XX".into() });
    assert!(err.to_string().contains("FR, FL, RR, RL"));
}

#[test]
fn foot_payload_adds_its_weight_at_the_foot() {
    let model = LegModel::a1_nominal(Leg::FR);
    let loaded = model.with_foot_payload(0.5);
    assert!((loaded.bodies()[2].mass - 0.726).abs() < 1e-12);
    let q = Vec3::new(0.2, 0.8, -1.5);
    // The payload's gravity torque is J^T (0, 0, m g) at the foot.
    let extra = model.foot_jacobian(&q).transpose() * Vec3::new(0.0, 0.0, 0.5 * 9.81);
    let diff = loaded.gravity(&q) - model.gravity(&q);
    assert!((diff - extra).amax() < 1e-12, "{diff:?} vs {extra:?}");
    assert!(model.try_with_foot_payload(-1.0).is_err());
    assert!(model.try_with_foot_payload(f64::NAN).is_err());
}

#[test]
fn parameter_vectors_round_trip_and_map_between_sets() {
    let model = LegModel::a1_true_2022(Leg::RL);
    let theta = model.params_full10();
    let rebuilt = model.with_params_full10(&theta).unwrap();
    let q = Vec3::new(-0.4, 2.0, -2.0);
    assert!((rebuilt.mass_matrix(&q) - model.mass_matrix(&q)).amax() < 1e-15);
    let p7 = model.params_paper7();
    assert_eq!(p7[3], model.bodies()[0].mass);
    assert_eq!(p7[0], theta[1]);
    assert_eq!(p7[6], theta[9]);
    assert_eq!(LegModel::paper7_names()[10], "thigh.m");
    assert_eq!(LegModel::full10_names()[27], "calf.Ixz");
    // Negative mass in a parameter vector is rejected.
    let mut bad = theta;
    bad[20] = -1.0;
    assert!(matches!(
        model.with_params_full10(&bad),
        Err(ModelError::NonPositiveMass { .. })
    ));
}
