//! Human pose: COCO-17 keypoint completion, pose classes and distance from body proportions.
