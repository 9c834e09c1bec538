//! Trajectory and hotspot metrics exactly as the peers compute them, and the CVH baseline.
