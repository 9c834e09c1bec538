//! PNG figures: loss curves, trajectories over frames, hotspot maps.
