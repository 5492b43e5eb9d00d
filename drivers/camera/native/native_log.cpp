// Routes what OpenCV, FFmpeg and GLib/GStreamer would print on stderr into softgrasp's own logging
// (src/native_log.rs hands every line to tracing at warn level): a line buffer behind std::cerr, which is
// where OpenCV 4.6's logger writes (it has no callback before 4.7), and the log callbacks of libavutil
// and GLib, looked up at run time (both are loaded as dependencies of libopencv_videoio; when one is not,
// its messages stay where they were). Rust's own stderr (fd 2) is untouched.
#include <cstdarg>
#include <cstdio>
#include <dlfcn.h>
#include <iostream>
#include <mutex>
#include <streambuf>
#include <string>

extern "C" void softgrasp_native_log_line(int source, int level, const char* line, size_t len);

namespace {

enum Source { OPENCV = 0, FFMPEG = 1, GLIB = 2 };

// One line at a time to Rust; OpenCV may log from several threads, so the buffer is locked.
class LineBuffer : public std::streambuf {
public:
    int overflow(int c) override {
        std::lock_guard<std::mutex> lock(mutex_);
        if (c != EOF) push(static_cast<char>(c));
        return c == EOF ? 0 : c;
    }
    std::streamsize xsputn(const char* s, std::streamsize n) override {
        std::lock_guard<std::mutex> lock(mutex_);
        for (std::streamsize i = 0; i < n; ++i) push(s[i]);
        return n;
    }
    int sync() override {
        std::lock_guard<std::mutex> lock(mutex_);
        flush_line();
        return 0;
    }

private:
    void push(char c) {
        if (c == '\n') {
            flush_line();
        } else {
            line_.push_back(c);
        }
    }
    void flush_line() {
        if (!line_.empty()) softgrasp_native_log_line(OPENCV, 0, line_.data(), line_.size());
        line_.clear();
    }
    std::mutex mutex_;
    std::string line_;
};

// libavutil's AV_LOG_WARNING: more verbose levels (info, verbose, debug) are dropped, as FFmpeg's own
// default printer would print info too but nothing a user of softgrasp needs.
const int AV_LOG_WARNING_LEVEL = 24;

void ffmpeg_callback(void*, int level, const char* fmt, va_list args) {
    if (level > AV_LOG_WARNING_LEVEL) return;
    char buf[1024];
    int n = std::vsnprintf(buf, sizeof buf, fmt, args);
    if (n <= 0) return;
    size_t len = static_cast<size_t>(n) < sizeof buf ? static_cast<size_t>(n) : sizeof buf - 1;
    while (len > 0 && (buf[len - 1] == '\n' || buf[len - 1] == '\r')) --len;
    if (len > 0) softgrasp_native_log_line(FFMPEG, level, buf, len);
}

// GLib's GLogFunc: (domain, level flags, message, user data).
void glib_callback(const char* domain, int level, const char* message, void*) {
    std::string line = domain ? std::string(domain) + ": " : std::string();
    if (message) line += message;
    softgrasp_native_log_line(GLIB, level, line.data(), line.size());
}

}  // namespace

// Returns a bit set: 1 = std::cerr routed, 2 = FFmpeg's callback set, 4 = GLib's default handler set.
extern "C" int softgrasp_route_native_logs() {
    static LineBuffer buffer;
    int routed = 0;
    std::cerr.rdbuf(&buffer);
    routed |= 1;
    using AvSetCallback = void (*)(void (*)(void*, int, const char*, va_list));
    if (auto set = reinterpret_cast<AvSetCallback>(dlsym(RTLD_DEFAULT, "av_log_set_callback"))) {
        set(ffmpeg_callback);
        routed |= 2;
    }
    using GLogFunc = void (*)(const char*, int, const char*, void*);
    using GSetDefault = GLogFunc (*)(GLogFunc, void*);
    if (auto set = reinterpret_cast<GSetDefault>(dlsym(RTLD_DEFAULT, "g_log_set_default_handler"))) {
        set(glib_callback, nullptr);
        routed |= 4;
    }
    return routed;
}
