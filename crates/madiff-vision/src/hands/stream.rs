//! A whole stream of frames tracked into a hands file (the JSON `madiff hands` writes and
//! `madiff prepare` reads), with what the tracker's stages took over the stream.

use super::{track, FrameRecord, HandRecord, HandTracker, HandsFile};
use crate::error::VisionError;
use image::RgbImage;

/// What tracking a stream took, summed over its frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamTimes {
    /// The tracker's wall time (ms).
    pub tracking_ms: f64,
    /// Frames on which the palm detector ran.
    pub palm_runs: usize,
    /// The palm detector's time (ms).
    pub palm_ms: f64,
    /// The landmark model's time (ms).
    pub landmarks_ms: f64,
}

/// Tracks the hands of every frame of `frames` in order, from a fresh track, into a hands file
/// that names its input `source`. `each` sees every frame with its index and its hands (to draw
/// them, or to count progress) before the next is read. An error of `frames` or of `each` ends
/// the run as it is; a stream without frames is an error naming `source`.
pub fn track_stream<E: From<VisionError>>(
    tracker: &mut HandTracker,
    frames: impl Iterator<Item = Result<RgbImage, E>>,
    source: String,
    mut each: impl FnMut(usize, RgbImage, &[HandRecord]) -> Result<(), E>,
) -> Result<(HandsFile, StreamTimes), E> {
    tracker.reset();
    let (mut records, mut size, mut times) = (Vec::new(), None, StreamTimes::default());
    for frame in frames {
        let frame = frame?;
        let index = records.len();
        size.get_or_insert(frame.dimensions());
        let t = std::time::Instant::now();
        let (hands, stages) = track(tracker, &frame)?;
        times.tracking_ms += t.elapsed().as_secs_f64() * 1e3;
        times.palm_ms += stages.palm_ms;
        times.palm_runs += usize::from(stages.palm_ms > 0.0);
        times.landmarks_ms += stages.landmarks_ms;
        each(index, frame, &hands)?;
        records.push(FrameRecord { frame: index, hands });
    }
    let [w, h] = match size {
        Some((w, h)) => [w, h],
        None => return Err(VisionError::Frame { what: source, message: "no frames".into() }.into()),
    };
    Ok((HandsFile { source, frame_size: [w, h], frames: records }, times))
}
