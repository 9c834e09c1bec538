//! The detector's answers stored in prepared clips: what the feature sources read.

use super::detector::GoalDetector;
use crate::error::Result;
use crate::prepare::Prepared;
use std::borrow::Cow;

/// Stores the detector's answer for each clip's frame in `Prepared::located_goal`, one clip
/// at a time.
pub fn annotate(det: &GoalDetector, items: &mut [Prepared]) -> Result<()> {
    for p in items {
        p.located_goal = Some(det.locate_one(p)?);
    }
    Ok(())
}

/// `items` annotated by `det` (a copy), or `items` themselves when there is no detector.
pub fn annotated<'a>(det: Option<&GoalDetector>, items: &'a [Prepared]) -> Result<Cow<'a, [Prepared]>> {
    match det {
        None => Ok(Cow::Borrowed(items)),
        Some(det) => {
            let mut owned = items.to_vec();
            annotate(det, &mut owned)?;
            Ok(Cow::Owned(owned))
        }
    }
}
