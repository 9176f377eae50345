//! Robot links that need no network: the in-process plant (lockstep) and a script (tests).

mod plant;
mod scripted;

pub use plant::PlantLink;
pub use scripted::{ScriptedLink, leg_state};
