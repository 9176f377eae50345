//! Robot links that need no network and no emulator: a script (tests). The in-process plant
//! link lives with the emulator (`leg_plant::PlantLink`, feature `loop-link`).

mod scripted;

pub use scripted::{ScriptedLink, leg_state};
