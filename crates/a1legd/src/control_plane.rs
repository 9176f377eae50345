//! control plane.
