//! plotting.
