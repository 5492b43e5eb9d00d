// The native log router (native/native_log.cpp): OpenCV's std::cerr, FFmpeg's and GLib's log callbacks
// into tracing. cc compiles it with the system C++ compiler and links libstdc++, which OpenCV links too.
fn main() {
    println!("cargo:rerun-if-changed=native/native_log.cpp");
    cc::Build::new()
        .cpp(true)
        .file("native/native_log.cpp")
        .flag_if_supported("-std=c++14")
        .warnings(true)
        .compile("softgrasp_native_log");
}
