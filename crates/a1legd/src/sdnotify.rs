//! sdnotify.
