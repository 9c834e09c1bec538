//! SIFT keypoints, matching, RANSAC homographies, chaining and frame/video input.
