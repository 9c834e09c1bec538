//! Online forecasting: `madiff serve`, a streaming service that answers every keyframe of a
//! camera's frames with the checkpoint's future hand trajectories, its live page, its client
//! and its load test.
//!
//! - [`protocol`]: the JSON and binary messages of the routes and the WebSocket;
//! - [`stream`]: one stream's per-frame work (decode, hands, homography) and its forecasts;
//! - [`predict`]: one clip in one request;
//! - [`server`]: the routes, the per-stream queues, the deadlines and the shutdown; [`pool`]: its
//!   worker threads and the pool of sessions they share; [`trackers`]: the shared hand trackers;
//! - [`limits`], [`metrics`]: what the service refuses and what it counts;
//! - [`page`]: the live page;
//! - [`client`], [`load`]: the reference client and the load test built on it.
#![warn(missing_docs)]

pub mod client;
pub mod limits;
pub mod load;
pub mod metrics;
pub mod page;
pub mod pool;
pub mod predict;
pub mod protocol;
pub mod server;
pub mod stream;
pub mod trackers;

pub use limits::Limits;
pub use server::{serve, signals, ServeConfig, Service, Stopped};
pub use stream::Shared;
