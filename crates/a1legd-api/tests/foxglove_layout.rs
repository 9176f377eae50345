//! The shipped Foxglove layout (docs/foxglove-layout.json) stays true to the channels: every
//! panel it places is configured, every message path names a channel and a field of its
//! schema, and the 3D panel reads the URDF topic and follows the frame the transforms hang
//! from.

use a1legd_api::recording::channels::{ROBOT_DESCRIPTION_TOPIC, channel_specs};
use a1legd_api::recording::robot_view::BASE_FRAME;
use serde_json::Value;
use std::collections::BTreeSet;

fn layout() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/foxglove-layout.json"
    );
    let text = std::fs::read_to_string(path).expect("docs/foxglove-layout.json");
    serde_json::from_str(&text).expect("the layout is JSON")
}

/// Panel ids at the leaves of the mosaic tree.
fn placed(node: &Value, out: &mut BTreeSet<String>) {
    match node {
        Value::String(id) => {
            out.insert(id.clone());
        }
        Value::Object(o) => {
            placed(&o["first"], out);
            placed(&o["second"], out);
        }
        other => panic!("unexpected mosaic node {other}"),
    }
}

/// Every string that looks like a message path (`/topic.field...`), with where it is.
fn message_paths(v: &Value, at: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::String(s) if s.starts_with('/') => out.push((at.to_string(), s.clone())),
        Value::Object(o) => o
            .iter()
            .for_each(|(k, v)| message_paths(v, &format!("{at}/{k}"), out)),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .for_each(|(i, v)| message_paths(v, &format!("{at}/{i}"), out)),
        _ => {}
    }
}

#[test]
fn every_placed_panel_is_configured_and_every_configured_panel_placed() {
    let l = layout();
    let mut ids = BTreeSet::new();
    placed(&l["layout"], &mut ids);
    let configured: BTreeSet<String> = l["configById"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    assert_eq!(ids, configured);
    for kind in ["3D!", "Plot!", "StateTransitions!", "RawMessages!"] {
        assert!(ids.iter().any(|id| id.starts_with(kind)), "no {kind} panel");
    }
}

#[test]
fn every_message_path_names_a_channel_and_a_field_of_its_schema() {
    let specs = channel_specs();
    let mut paths = Vec::new();
    message_paths(&layout()["configById"], "", &mut paths);
    assert!(paths.len() >= 20, "{paths:?}");
    for (at, path) in paths {
        let (topic, rest) = path.split_once('.').unwrap_or((path.as_str(), ""));
        let spec = specs
            .iter()
            .find(|s| s.topic == topic)
            .unwrap_or_else(|| panic!("{at}: {path} names no channel"));
        if rest.is_empty() {
            continue;
        }
        let field = rest.split(['[', '.']).next().unwrap();
        let schema = spec.json_schema().expect("plotted channels are JSON");
        assert!(
            schema["properties"].get(field).is_some(),
            "{at}: {path}: {topic} has no field {field}"
        );
    }
}

#[test]
fn the_3d_panel_draws_the_urdf_topic_on_the_base_frame() {
    let l = layout();
    let (_, panel) = l["configById"]
        .as_object()
        .unwrap()
        .iter()
        .find(|(id, _)| id.starts_with("3D!"))
        .unwrap();
    assert_eq!(panel["followTf"], BASE_FRAME);
    let urdf_layers: Vec<&Value> = panel["layers"]
        .as_object()
        .unwrap()
        .values()
        .filter(|layer| layer["layerId"] == "foxglove.Urdf")
        .collect();
    assert_eq!(urdf_layers.len(), 1);
    assert_eq!(urdf_layers[0]["sourceType"], "topic");
    assert_eq!(urdf_layers[0]["topic"], ROBOT_DESCRIPTION_TOPIC);
}
