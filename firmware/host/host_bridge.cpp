// Copyright 2026 servo_fts developers
//
// Licensed under the Apache License, Version 2.0 (the "License");
// you may not use this file except in compliance with the License.
// You may obtain a copy of the License at
//
//     http://www.apache.org/licenses/LICENSE-2.0
//
// Unless required by applicable law or agreed to in writing, software
// distributed under the License is distributed on an "AS IS" BASIS,
// WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
// See the License for the specific language governing permissions and
// limitations under the License.

// The PMS bridge firmware core run as a host process: a POSIX pseudo-terminal stands for the USB
// serial port, a mapped file (analog_bus.h) for the analog pins, the process clock for micros().
// Everything the bridge decides is the unchanged core (../pms_bridge/bridge_core.cpp); this file
// models only what the board layer and the analog front end do on the Due.
//
//   pms_bridge_host [--link PATH] [--analog FILE] [--heartbeat-ms N] [--period-us N]
//                   [--encoder-cpr N] [--duration S]
//
// Prints "PTY <slave>" (and "LINK <path>") once the port is ready, like bridge_emulator.
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <cmath>
#include <string>

#include "../pms_bridge/bridge_core.h"
#include "analog_bus.h"

namespace {

volatile sig_atomic_t g_stop = 0;
void onSignal(int) { g_stop = 1; }

uint64_t monoUs() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

int usage(const char* why) {
  fprintf(stderr, "pms_bridge_host: %s\n", why);
  return 2;
}

// The board: DAC0 + difference amplifier + relay into the PMS input, the pty as the serial port.
class HostIO : public pms::BridgeIO {
 public:
  HostIO(int fd, pms::AnalogBus* bus, const pms::BridgeConfig& cfg) : fd_(fd), bus_(bus), cfg_(cfg) {}
  void writeDac(uint16_t code) override {
    bus_->dacCode = code;
    update();
  }
  void setRelay(bool closed) override {
    if (bus_->relay && !closed) bus_->relayOpenUs = (uint32_t)monoUs();
    bus_->relay = closed ? 1 : 0;
    update();
  }
  bool estopInput() override { return ((volatile pms::AnalogBus*)bus_)->estopIn != 0; }
  void send(const uint8_t* p, size_t n) override {
    while (n) {
      ssize_t k = write(fd_, p, n);
      if (k <= 0) {  // host not reading (EAGAIN) or gone (EIO): a UART would drop it too
        bus_->txDropped += (uint32_t)n;
        return;
      }
      p += k;
      n -= (size_t)k;
    }
  }

 private:
  void update() {
    // The analog output chain of firmware/README.md; the relay's NC contact holds exactly 0 V.
    float dacV = cfg_.dacVmin + (float)bus_->dacCode / (float)cfg_.dacMaxCode * (cfg_.dacVmax - cfg_.dacVmin);
    bus_->pmsV = bus_->relay ? cfg_.outG * (dacV - cfg_.outVmid) : 0.0f;
  }
  int fd_;
  pms::AnalogBus* bus_;
  pms::BridgeConfig cfg_;
};

// The tacho network and the 12-bit ADC: adc_volts = V0 + K * tacho, quantized and railed.
uint16_t adcCode(float tachoV, const pms::BridgeConfig& c) {
  float v = c.tachoV0 + c.tachoK * (std::isfinite(tachoV) ? tachoV : 1e9f);
  float code = std::floor(v / c.adcVref * (float)c.adcMaxCode + 0.5f);
  if (!(code > 0.0f)) return 0;
  if (code > (float)c.adcMaxCode) return c.adcMaxCode;
  return (uint16_t)code;
}

}  // namespace

int main(int argc, char** argv) {
  std::string link, analog;
  pms::BridgeConfig cfg = pms::defaultConfig();
  cfg.bridgeId = "PMSHOST";
  double duration = -1.0;
  for (int i = 1; i < argc; i++) {
    std::string a = argv[i];
    if (i + 1 >= argc) return usage(("missing value for " + a).c_str());
    const char* v = argv[++i];
    char* end = 0;
    if (a == "--link") {
      link = v;
    } else if (a == "--analog") {
      analog = v;
    } else if (a == "--heartbeat-ms" || a == "--period-us" || a == "--encoder-cpr") {
      long n = strtol(v, &end, 10);
      if (*end || n < 0 || (n == 0 && a != "--encoder-cpr") || n > 1000000)
        return usage((a + ": not a positive integer: " + v).c_str());
      if (a == "--heartbeat-ms") {
        if (n > 65535) return usage("--heartbeat-ms: at most 65535");
        cfg.heartbeatMs = (uint16_t)n;
      } else if (a == "--period-us") {
        cfg.samplePeriodUs = (uint32_t)n;
      } else {
        cfg.encoderCpr = (uint32_t)n;
      }
    } else if (a == "--duration") {
      duration = strtod(v, &end);
      if (*end || !(duration > 0)) return usage((std::string("--duration: not a positive number: ") + v).c_str());
    } else {
      return usage(("unknown option " + a).c_str());
    }
  }

  // The analog bus: a shared file when a plant is attached, else private memory (inputs at 0).
  pms::AnalogBus* bus = 0;
  if (!analog.empty()) {
    int afd = open(analog.c_str(), O_RDWR | O_CREAT, 0600);
    if (afd < 0 || ftruncate(afd, sizeof(pms::AnalogBus)) != 0)
      return usage(("cannot open --analog " + analog + ": " + strerror(errno)).c_str());
    void* m = mmap(0, sizeof(pms::AnalogBus), PROT_READ | PROT_WRITE, MAP_SHARED, afd, 0);
    close(afd);
    if (m == MAP_FAILED) return usage(("cannot map --analog " + analog + ": " + strerror(errno)).c_str());
    bus = static_cast<pms::AnalogBus*>(m);
  } else {
    bus = static_cast<pms::AnalogBus*>(calloc(1, sizeof(pms::AnalogBus)));
  }

  int master = posix_openpt(O_RDWR | O_NOCTTY);
  if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) return usage("cannot open a pseudo-terminal");
  const char* slaveName = ptsname(master);
  if (!slaveName) return usage("cannot name the pseudo-terminal");
  std::string slavePath = slaveName;
  // Hold the slave open ourselves so the master never reads EIO between host connections.
  int slave = open(slavePath.c_str(), O_RDWR | O_NOCTTY);
  if (slave < 0) return usage("cannot open the pseudo-terminal slave");
  termios tio;
  if (tcgetattr(slave, &tio) == 0) {
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
  }
  fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
  if (!link.empty()) {
    std::string tmp = link + ".tmp" + std::to_string((long)getpid());
    unlink(tmp.c_str());
    if (symlink(slavePath.c_str(), tmp.c_str()) != 0 || rename(tmp.c_str(), link.c_str()) != 0)
      return usage(("cannot create --link " + link + ": " + strerror(errno)).c_str());
  }

  struct sigaction sa;
  memset(&sa, 0, sizeof sa);
  sa.sa_handler = onSignal;
  sigaction(SIGTERM, &sa, 0);
  sigaction(SIGINT, &sa, 0);
  signal(SIGPIPE, SIG_IGN);

  HostIO io(master, bus, cfg);
  pms::Bridge bridge(io, cfg);
  bus->relay = 0;
  bus->magic = pms::ANALOG_BUS_MAGIC;
  bus->version = pms::ANALOG_BUS_VERSION;
  uint64_t t0 = monoUs();
  bridge.begin((uint32_t)t0);
  printf("PTY %s\n", slavePath.c_str());
  if (!link.empty()) printf("LINK %s\n", link.c_str());
  fflush(stdout);

  uint8_t rx[4096];
  while (!g_stop) {
    uint64_t now64 = monoUs();
    if (duration > 0 && (double)(now64 - t0) * 1e-6 >= duration) break;
    uint32_t now = (uint32_t)now64;  // micros(): wraps every 71.6 min like the Due's
    if (bridge.sampleDue(now)) {
      volatile pms::AnalogBus* vb = bus;
      bridge.onSample(now, adcCode(vb->tachoV, cfg), vb->encCounts);
    }
    bridge.poll(now);
    // Wait for input until the next sample is due (at most one period).
    pollfd pfd = {master, POLLIN, 0};
    uint32_t wait = bridge.usUntilSample((uint32_t)monoUs());
    if (wait > cfg.samplePeriodUs) wait = cfg.samplePeriodUs;
    timespec ts = {(time_t)(wait / 1000000u), (long)(wait % 1000000u) * 1000L};
    if (ppoll(&pfd, 1, &ts, 0) > 0 && (pfd.revents & POLLIN)) {
      ssize_t n = read(master, rx, sizeof rx);
      if (n > 0) bridge.receive(rx, (size_t)n, (uint32_t)monoUs());
    }
    bus->armed = bridge.armed() ? 1 : 0;
    bus->status = bridge.status();
    bus->rxErrors = bridge.rxErrors();
    bus->hbTimeouts = bridge.hbTimeouts;
    bus->nowUs = (uint32_t)monoUs();
    bus->lastRxUs = bridge.lastRxUs();
    bus->loops++;
  }
  io.setRelay(false);  // the board's reset state: relay released
  if (!link.empty()) unlink(link.c_str());
  close(slave);
  close(master);
  return 0;
}
