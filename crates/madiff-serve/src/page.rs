//! The live page served at `GET /`: pick a video file or the webcam, stream its frames to the
//! service, and draw the past track and the forecast samples over the video as they arrive.

/// The page (HTML with its script; no other assets).
pub const INDEX_HTML: &str = include_str!("page/index.html");

#[cfg(test)]
mod tests {
    #[test]
    fn the_page_speaks_the_service_protocol() {
        let p = super::INDEX_HTML;
        for needle in ["/v1/streams", "setUint32(0, header.length, true)", "\"forecast\"", "type: \"end\""] {
            assert!(p.contains(needle), "the page lacks {needle}");
        }
    }
}
