//! Helpers shared by the loopback hardware-in-the-loop tests.
