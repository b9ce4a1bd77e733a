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

// PMS DAQ bridge, protocol v1.1 (docs/serial.md), reference sketch for the Arduino Due: the board layer.
//
// *** UNTESTED ON HARDWARE. *** The portable core (bridge_core.h/.cpp: parser, state machine,
// watchdog logic, conversions) is built and tested on the host and cross-compiled for the
// Cortex-M3 in CI; this file (pins, ADC, DAC, relay, USB serial, SAM3X watchdog) is not, because
// the Due's Arduino core is not packaged here. Read firmware/README.md (wiring, calibration,
// safety, what is verified where) before connecting it to a PMS.
//
// What it does: every 1000 us it samples the tacho (ADC A0) and the encoder count; it answers
// each valid request frame from the host with exactly one reply; it drives the PMS control
// input through DAC0 + a level-shift stage (+-2.5 V) only while ARMED, and releases the output
// relay (PMS input tied to 0 V) when DISARMED. It disarms on HELLO, on ESTOP, on the e-stop
// input (latched as S_ESTOP_INPUT until an accepted ARM, kept across HELLO; ARM is NAKed
// BAD_VALUE while the input is held), and when no valid frame has arrived for HEARTBEAT_MS
// (the heartbeat watchdog). The SAM3X hardware watchdog
// resets the board (relay released at reset) if loop() ever stalls for WDT_MS.
//
// Board: Arduino Due (SAM3X8E, 3.3 V I/O, two 12-bit DACs, 12-bit ADC, native USB).
// Host link: the native USB port (SerialUSB; the baud rate is ignored) or the programming port
// (Serial at 921600 baud) -- select with USE_NATIVE_USB.

#include <Arduino.h>

#include "bridge_core.h"

// ---------------------------------------------------------------- configuration
#define USE_NATIVE_USB 1
#if USE_NATIVE_USB
#define LINK SerialUSB
#else
#define LINK Serial
#endif
static const uint32_t BAUD = 921600;
static const uint16_t HEARTBEAT_MS = 50;
static const uint32_t SAMPLE_PERIOD_US = 1000;
static const uint32_t WDT_MS = 100;
static const float U_LIMIT_V = 2.5f;

// Pins (see README wiring table)
static const int PIN_TACHO = A0;       // tacho through the divider/offset network
static const int PIN_ENC_A = 2;        // optional quadrature encoder
static const int PIN_ENC_B = 3;
static const int PIN_RELAY = 7;        // HIGH = output relay closed (PMS input driven by the op-amp)
static const int PIN_ESTOP_IN = 8;     // optional e-stop button to GND (INPUT_PULLUP); LOW = stop
static const bool HAVE_ENCODER = false;
static const uint32_t ENCODER_CPR = 0;  // counts per revolution (x4 decoding) if HAVE_ENCODER

// Analog calibration (measure on the built board, see README "Calibration")
// tacho: adc_volts = TACHO_V0 + TACHO_K * tacho_volts      (network: 120k / 27k to 3.3 V / 33k)
static const float ADC_VREF = 3.3f;
static const float TACHO_V0 = 1.615f;  // ADC volts with the tacho input shorted (nominal)
static const float TACHO_K = 0.110f;   // ADC volts per tacho volt (nominal)
// output: pms_volts = OUT_G * (dac_volts - OUT_VMID)   (difference amplifier, Rf/Rin = 2.4)
static const float DAC_VMIN = 3.3f / 6.0f, DAC_VMAX = 5.0f * 3.3f / 6.0f;  // SAM3X DAC span
static const float OUT_VMID = 1.65f;
static const float OUT_G = 2.4f;

// The protocol, parser, state machine and analog conversions are the portable core
// (bridge_core.h/.cpp, compiled by the Arduino IDE with this sketch): this file is only the board.
static pms::BridgeConfig makeConfig() {
  pms::BridgeConfig c = pms::defaultConfig();
  c.heartbeatMs = HEARTBEAT_MS;
  c.samplePeriodUs = SAMPLE_PERIOD_US;
  c.uLimitV = U_LIMIT_V;
  c.encoderCpr = HAVE_ENCODER ? ENCODER_CPR : 0;
  c.adcVref = ADC_VREF;
  c.tachoV0 = TACHO_V0;
  c.tachoK = TACHO_K;
  c.dacVmin = DAC_VMIN;
  c.dacVmax = DAC_VMAX;
  c.outVmid = OUT_VMID;
  c.outG = OUT_G;
  return c;
}

class DueIO : public pms::BridgeIO {
 public:
  // analogWrite on DAC0 with 12-bit resolution maps 0..4095 onto DAC_VMIN..DAC_VMAX
  void writeDac(uint16_t code) override { analogWrite(DAC0, code); }
  void setRelay(bool closed) override { digitalWrite(PIN_RELAY, closed ? HIGH : LOW); }
  void send(const uint8_t* p, size_t n) override { LINK.write(p, n); }
  bool estopInput() override { return digitalRead(PIN_ESTOP_IN) == LOW; }
};

static DueIO io;
static pms::Bridge bridge(io, makeConfig());
static volatile int32_t encCount = 0;

// ---------------------------------------------------------------- encoder (optional)
static void encIsr() {
  static uint8_t prev = 0;
  uint8_t s = (digitalRead(PIN_ENC_A) << 1) | digitalRead(PIN_ENC_B);
  static const int8_t tab[16] = {0, -1, 1, 0, 1, 0, 0, -1, -1, 0, 0, 1, 0, 1, -1, 0};
  encCount += tab[(prev << 2) | s];
  prev = s;
}

// ---------------------------------------------------------------- Arduino entry points
void watchdogSetup(void) {}  // the Due core disables the WDT unless this is defined

void setup() {
  pinMode(PIN_RELAY, OUTPUT);
  digitalWrite(PIN_RELAY, LOW);  // output released before anything else
  pinMode(PIN_ESTOP_IN, INPUT_PULLUP);
  analogWriteResolution(12);
  analogReadResolution(12);
  if (HAVE_ENCODER) {
    pinMode(PIN_ENC_A, INPUT_PULLUP);
    pinMode(PIN_ENC_B, INPUT_PULLUP);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_A), encIsr, CHANGE);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_B), encIsr, CHANGE);
  }
  bridge.begin(micros());  // relay open, DAC at 0 V
  LINK.begin(BAUD);
  watchdogEnable(WDT_MS);
}

void loop() {
  watchdogReset();
  uint32_t now = micros();
  if (bridge.sampleDue(now)) {
    uint16_t code = (uint16_t)analogRead(PIN_TACHO);
    noInterrupts();
    int32_t enc = encCount;
    interrupts();
    bridge.onSample(now, code, enc);
  }
  bridge.poll(micros());
  uint8_t chunk[64];
  size_t n = 0;
  while (LINK.available() && n < sizeof chunk) chunk[n++] = (uint8_t)LINK.read();
  if (n) bridge.receive(chunk, n, micros());
}
