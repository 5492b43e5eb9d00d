//! Camera capture and ArUco cube pose with OpenCV.
