// Host build of the firmware's protocol and board logic, for tests (drivers/tactile/tests/firmware.rs
// compiles it with g++ and drives it):
//   host_test encode-board         canonical board->host frames on stdout (binary)
//   host_test encode-host          canonical host->board frames on stdout (binary)
//   host_test decode               decode stdin with the firmware decoder; one line per frame, then stats
//   host_test board [SECONDS]      run the firmware's Board logic on a new pseudo-terminal with a synthetic
//                                  MPR121; prints the terminal's path on the first line of stdout
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "softgrasp_tactile/board_logic.h"

using namespace sgp;

static void out(const uint8_t* b, uint8_t n) { fwrite(b, 1, n, stdout); }

static void canonical_tactile(uint8_t k, uint16_t* filtered, uint16_t* baseline) {
  for (uint8_t i = 0; i < CHANNELS; i++) {
    filtered[i] = (uint16_t)(700 - 10 * i - k);
    baseline[i] = (uint16_t)(720 - 4 * i);
  }
}

static int encode_board() {
  uint8_t f[MAX_FRAME];
  out(f, encode_version(f, 0, PROTOCOL_VERSION, FW_MAJOR, FW_MINOR, FW_PATCH, CHANNELS, MAX_RATE_HZ, 500));
  out(f, encode_board_heartbeat(f, 0, 123456, STATUS_INFLATING, 128, NO_PRESSURE));
  uint16_t filtered[CHANNELS], baseline[CHANNELS];
  for (uint8_t k = 0; k < 3; k++) {
    canonical_tactile(k, filtered, baseline);
    out(f, encode_tactile(f, k, 1000 + 10 * k, (uint16_t)(0x0005 << k), filtered, baseline));
  }
  out(f, encode_ack(f, 0, 7, K_PUMP, ACK_OK));
  out(f, encode_error(f, 0, ERR_WATCHDOG, 512, "host heartbeat lost: deflated"));
  canonical_tactile(3, filtered, baseline);
  out(f, encode_tactile(f, 65535, 0xFFFFFFF0UL, 0x0FFF, filtered, baseline));
  return 0;
}

static int encode_host() {
  uint8_t f[MAX_FRAME];
  out(f, encode_hello(f, 0, PROTOCOL_VERSION, 500));
  out(f, encode_host_heartbeat(f, 0));
  out(f, encode_host_heartbeat(f, 1));
  out(f, encode_set_rate(f, 0, 100));
  out(f, encode_pump(f, 7, PUMP_INFLATE, 1200, 30000));
  out(f, encode_pump(f, 8, PUMP_DEFLATE, 0, 0));
  out(f, encode_pump(f, 9, PUMP_HOLD, 0, 0));
  return 0;
}

static int decode() {
  Decoder d;
  int c;
  while ((c = getchar()) != EOF) {
    d.push((uint8_t)c);
    while (d.next()) {
      printf("frame kind=0x%02X seq=%u payload=", d.kind(), d.seq());
      for (uint8_t i = 0; i < d.len(); i++) printf("%02x", d.payload()[i]);
      printf("\n");
    }
  }
  printf("stats frames=%u corrupt=%u garbage=%u\n", d.frames(), d.corrupt(), d.garbage());
  return 0;
}

// ---- the board on a pseudo-terminal ----

static uint64_t mono_us() {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (uint64_t)ts.tv_sec * 1000000ULL + (uint64_t)ts.tv_nsec / 1000ULL;
}

struct PosixHal {
  int fd;
  uint64_t start_us;
  bool pump;
  bool valve_open;

  uint32_t millis() { return (uint32_t)((mono_us() - start_us) / 1000ULL); }
  uint32_t micros() { return (uint32_t)(mono_us() - start_us); }

  int read_byte() {
    uint8_t b;
    ssize_t n = read(fd, &b, 1);
    return n == 1 ? b : -1;
  }

  void write(const uint8_t* b, uint8_t n) {
    // Like a full USB-serial buffer: wait a little, then drop what does not fit.
    uint8_t done = 0;
    for (int tries = 0; done < n && tries < 20; tries++) {
      ssize_t w = ::write(fd, b + done, n - done);
      if (w > 0) {
        done = (uint8_t)(done + w);
      } else {
        struct pollfd p = {fd, POLLOUT, 0};
        poll(&p, 1, 1);
      }
    }
  }

  // A synthetic MPR121: baselines 720-4i counts; a press moves around the 12 electrodes every 250 ms.
  uint8_t read_sensor(uint16_t* filtered, uint16_t* baseline, uint16_t* touched) {
    uint32_t t = millis();
    uint8_t pressed = (uint8_t)((t / 250) % CHANNELS);
    *touched = 0;
    for (uint8_t i = 0; i < CHANNELS; i++) {
      baseline[i] = (uint16_t)(720 - 4 * i);
      filtered[i] = (uint16_t)(baseline[i] - 2 - (i == pressed ? 60 : 0));
      if (baseline[i] - filtered[i] >= 12) *touched |= (uint16_t)(1u << i);
    }
    return 0;
  }

  void set_pump(bool on) {
    if (on != pump) fprintf(stderr, "%u ms: pump %s\n", millis(), on ? "on" : "off");
    pump = on;
  }
  void set_valve_open(bool open) {
    if (open != valve_open) fprintf(stderr, "%u ms: valve %s\n", millis(), open ? "open" : "closed");
    valve_open = open;
  }
  uint16_t pressure_pa() { return NO_PRESSURE; }
};

static int run_board(double seconds) {
  int master = posix_openpt(O_RDWR | O_NOCTTY);
  if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
    perror("host_test: cannot create a pseudo-terminal");
    return 1;
  }
  const char* name = ptsname(master);
  if (!name) {
    perror("host_test: ptsname");
    return 1;
  }
  // Hold the slave open in raw mode: before the host opens it, echo and line buffering would otherwise
  // bounce the board's frames back, and a slave with no opener makes the master read fail.
  int slave = open(name, O_RDWR | O_NOCTTY);
  struct termios tio;
  if (slave < 0 || tcgetattr(slave, &tio) != 0) {
    perror("host_test: cannot open the slave side");
    return 1;
  }
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio);
  fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
  printf("%s\n", name);
  fflush(stdout);

  PosixHal hal = {master, mono_us(), true, false};
  Board<PosixHal> board(hal);
  board.begin();
  uint64_t end = mono_us() + (uint64_t)(seconds * 1e6);
  while (mono_us() < end) {
    board.poll();
    struct pollfd p = {master, POLLIN, 0};
    poll(&p, 1, 1);
  }
  close(slave);
  close(master);
  return 0;
}

int main(int argc, char** argv) {
  signal(SIGPIPE, SIG_IGN);
  if (argc >= 2 && strcmp(argv[1], "encode-board") == 0) return encode_board();
  if (argc >= 2 && strcmp(argv[1], "encode-host") == 0) return encode_host();
  if (argc >= 2 && strcmp(argv[1], "decode") == 0) return decode();
  if (argc >= 2 && strcmp(argv[1], "board") == 0) return run_board(argc >= 3 ? atof(argv[2]) : 60.0);
  fprintf(stderr, "usage: host_test encode-board | encode-host | decode | board [SECONDS]\n");
  return 2;
}
