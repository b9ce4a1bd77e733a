// PMS DAQ bridge, protocol v1.1 (docs/serial.md), reference sketch for the Arduino Due.
//
// *** UNTESTED ON HARDWARE. Not compiled in this repository's CI. ***
// Read firmware/README.md (wiring, calibration, safety) before connecting it to a PMS.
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

// ---------------------------------------------------------------- configuration
#define USE_NATIVE_USB 1
#if USE_NATIVE_USB
#define LINK SerialUSB
#else
#define LINK Serial
#endif
static const uint32_t BAUD = 921600;
static const uint8_t PROTO_MAJOR = 1, PROTO_MINOR = 1;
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

// ---------------------------------------------------------------- protocol constants
enum : uint8_t { SOF = 0xA5 };
enum : uint8_t {
  T_HELLO = 0x01, T_HEARTBEAT = 0x02, T_SET_VOLTAGE = 0x03, T_ESTOP = 0x04, T_ARM = 0x05,
  T_HELLO_ACK = 0x81, T_SAMPLE = 0x82, T_NAK = 0xEE
};
enum : uint16_t {
  S_ARMED = 1 << 0, S_ESTOP = 1 << 1, S_HB_TIMEOUT = 1 << 2, S_CLAMPED = 1 << 3,
  S_ENCODER = 1 << 4, S_LOCKSTEP = 1 << 5, S_ADC_OVERRANGE = 1 << 6, S_ESTOP_INPUT = 1 << 7
};
enum : uint8_t { NAK_UNKNOWN_TYPE = 1, NAK_BAD_LENGTH = 2, NAK_VERSION = 3, NAK_NO_SESSION = 4, NAK_BAD_VALUE = 5 };
static const int32_t NO_ENCODER = INT32_MIN;

static int payloadLen(uint8_t type) {
  switch (type) {
    case T_HELLO: return 4;
    case T_HEARTBEAT: case T_ESTOP: case T_ARM: return 0;
    case T_SET_VOLTAGE: return 4;
    case T_HELLO_ACK: return 26;
    case T_SAMPLE: return 20;
    case T_NAK: return 2;
    default: return -1;  // unknown: treated like garbage
  }
}

static uint16_t crc16(const uint8_t* p, size_t n) {  // CRC-16/CCITT-FALSE
  uint16_t crc = 0xFFFF;
  while (n--) {
    crc ^= (uint16_t)(*p++) << 8;
    for (int i = 0; i < 8; i++) crc = (crc & 0x8000) ? (crc << 1) ^ 0x1021 : (crc << 1);
  }
  return crc;
}

// ---------------------------------------------------------------- state
static bool session = false, armed = false;
static uint16_t flags = 0;
static float commandV = 0.0f;        // at the output terminal (0 while disarmed)
static uint32_t lastRxMs = 0;
static uint16_t rxErrors = 0;
static uint32_t sampleTimeUs = 0;    // time of the latest ADC sample
static float tachoV = 0.0f;
static volatile int32_t encCount = 0;
static uint32_t nextSampleUs = 0;

static uint8_t lastReq[38], lastReply[38];  // at-most-once: a retried request gets the cached reply
static size_t lastReqLen = 0, lastReplyLen = 0;

static uint8_t rxBuf[64];
static size_t rxLen = 0;
static uint32_t lastByteUs = 0;

// ---------------------------------------------------------------- output stage
static void writeOutput(float v) {  // v: volts at the PMS input
  float dac = OUT_VMID + v / OUT_G;
  if (dac < DAC_VMIN) dac = DAC_VMIN;
  if (dac > DAC_VMAX) dac = DAC_VMAX;
  // analogWrite on DAC0 with 12-bit resolution maps 0..4095 onto DAC_VMIN..DAC_VMAX
  int code = (int)((dac - DAC_VMIN) / (DAC_VMAX - DAC_VMIN) * 4095.0f + 0.5f);
  analogWrite(DAC0, code);
}

static void disarm(uint16_t why) {
  digitalWrite(PIN_RELAY, LOW);  // PMS input tied to 0 V by the relay's NC contact, first
  armed = false;
  flags |= why;
  commandV = 0.0f;
  writeOutput(0.0f);
}

static void arm() {
  commandV = 0.0f;
  writeOutput(0.0f);
  flags &= ~(S_ESTOP | S_ESTOP_INPUT | S_HB_TIMEOUT);
  armed = true;
  digitalWrite(PIN_RELAY, HIGH);
}

// ---------------------------------------------------------------- replies
static void put16(uint8_t* p, uint16_t v) { p[0] = v; p[1] = v >> 8; }
static void put32(uint8_t* p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = v >> (8 * i); }
static void putf(uint8_t* p, float f) { uint32_t v; memcpy(&v, &f, 4); put32(p, v); }

static void sendFrame(uint8_t type, uint8_t seq, const uint8_t* payload, uint8_t len) {
  uint8_t f[6 + 32];
  f[0] = SOF; f[1] = len; f[2] = type; f[3] = seq;
  memcpy(f + 4, payload, len);
  put16(f + 4 + len, crc16(f + 1, 3 + len));
  memcpy(lastReply, f, 6 + len);
  lastReplyLen = 6 + len;
  LINK.write(f, 6 + len);
}

static void sendNak(uint8_t seq, uint8_t code, uint8_t reqType) {
  uint8_t p[2] = {code, reqType};
  sendFrame(T_NAK, seq, p, 2);
}

static void sendSample(uint8_t seq) {
  uint8_t p[20];
  uint16_t st = flags | (armed ? S_ARMED : 0) | (HAVE_ENCODER ? S_ENCODER : 0);
  put32(p, sampleTimeUs);
  putf(p + 4, tachoV);
  put32(p + 8, (uint32_t)(HAVE_ENCODER ? encCount : NO_ENCODER));
  putf(p + 12, commandV);
  put16(p + 16, st);
  put16(p + 18, rxErrors);
  sendFrame(T_SAMPLE, seq, p, 20);
}

static void sendHelloAck(uint8_t seq) {
  uint8_t p[26] = {0};
  p[0] = PROTO_MAJOR; p[1] = PROTO_MINOR;
  put16(p + 2, HAVE_ENCODER ? 1 : 0);
  put16(p + 4, HEARTBEAT_MS);
  put32(p + 6, SAMPLE_PERIOD_US);
  put32(p + 10, ENCODER_CPR);
  putf(p + 14, U_LIMIT_V);
  memcpy(p + 18, "PMSDUE1", 7);
  sendFrame(T_HELLO_ACK, seq, p, 26);
}

// ---------------------------------------------------------------- request handling
static void handle(uint8_t type, uint8_t seq, const uint8_t* pl) {
  lastRxMs = millis();
  switch (type) {
    case T_HELLO:
      disarm(0);
      // A new session forgets the host's own ESTOP (the host sends one on every link loss) but
      // not the e-stop input: S_ESTOP_INPUT (and with it S_ESTOP) stays until an accepted ARM,
      // so the host sees an operator stop that happened while it was away.
      flags &= ~S_ESTOP;
      if (flags & S_ESTOP_INPUT) flags |= S_ESTOP;
      if (pl[0] != PROTO_MAJOR) { session = false; sendNak(seq, NAK_VERSION, type); return; }
      session = true;
      sendHelloAck(seq);
      return;
    case T_ESTOP:
      disarm(S_ESTOP);
      break;
    case T_HEARTBEAT:
      break;
    case T_ARM:
      if (!session) { sendNak(seq, NAK_NO_SESSION, type); return; }
      if (digitalRead(PIN_ESTOP_IN) == LOW) { sendNak(seq, NAK_BAD_VALUE, type); return; }  // button held
      arm();
      break;
    case T_SET_VOLTAGE: {
      if (!session) { sendNak(seq, NAK_NO_SESSION, type); return; }
      float v; uint32_t raw = pl[0] | (pl[1] << 8) | (pl[2] << 16) | ((uint32_t)pl[3] << 24);
      memcpy(&v, &raw, 4);
      if (!isfinite(v)) { commandV = 0.0f; writeOutput(0.0f); sendNak(seq, NAK_BAD_VALUE, type); return; }
      if (v > U_LIMIT_V || v < -U_LIMIT_V) { flags |= S_CLAMPED; v = v > 0 ? U_LIMIT_V : -U_LIMIT_V; }
      else flags &= ~S_CLAMPED;
      if (armed) { commandV = v; writeOutput(v); }
      break;
    }
    default:
      sendNak(seq, NAK_UNKNOWN_TYPE, type);
      return;
  }
  sendSample(seq);
}

// Streaming decoder: same rules as servo_fts/hw/protocol.py Decoder (drop one byte and rescan
// on any header/CRC failure; drop a partial frame older than 5 ms).
static void decode() {
  for (;;) {
    size_t i = 0;
    while (i < rxLen && rxBuf[i] != SOF) i++;
    if (i) { memmove(rxBuf, rxBuf + i, rxLen - i); rxLen -= i; }
    if (rxLen < 4) return;
    int len = payloadLen(rxBuf[2]);
    if (len < 0 || len != rxBuf[1]) { rxErrors++; memmove(rxBuf, rxBuf + 1, --rxLen); continue; }
    size_t total = 6 + len;
    if (rxLen < total) return;
    uint16_t crc = rxBuf[total - 2] | (rxBuf[total - 1] << 8);
    if (crc16(rxBuf + 1, 3 + len) != crc) { rxErrors++; memmove(rxBuf, rxBuf + 1, --rxLen); continue; }
    if (rxBuf[2] != T_HELLO && total == lastReqLen && memcmp(rxBuf, lastReq, total) == 0) {
      lastRxMs = millis();  // a retry (same SEQ and payload): answer again, do not execute twice
      LINK.write(lastReply, lastReplyLen);
    } else {
      memcpy(lastReq, rxBuf, total);
      lastReqLen = total;
      handle(rxBuf[2], rxBuf[3], rxBuf + 4);
    }
    memmove(rxBuf, rxBuf + total, rxLen - total);
    rxLen -= total;
  }
}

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
  writeOutput(0.0f);
  if (HAVE_ENCODER) {
    pinMode(PIN_ENC_A, INPUT_PULLUP);
    pinMode(PIN_ENC_B, INPUT_PULLUP);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_A), encIsr, CHANGE);
    attachInterrupt(digitalPinToInterrupt(PIN_ENC_B), encIsr, CHANGE);
  }
  LINK.begin(BAUD);
  watchdogEnable(WDT_MS);
  nextSampleUs = micros();
}

void loop() {
  watchdogReset();
  uint32_t now = micros();
  if ((int32_t)(now - nextSampleUs) >= 0) {
    nextSampleUs += SAMPLE_PERIOD_US;
    int code = analogRead(PIN_TACHO);
    float adcV = code * (ADC_VREF / 4095.0f);
    tachoV = (adcV - TACHO_V0) / TACHO_K;
    if (code <= 2 || code >= 4093) flags |= S_ADC_OVERRANGE; else flags &= ~S_ADC_OVERRANGE;
    sampleTimeUs = now;
  }
  if (armed && (millis() - lastRxMs) > HEARTBEAT_MS) disarm(S_HB_TIMEOUT);
  // e-stop input: latched even while disarmed (a press during a link outage must be reported)
  if (digitalRead(PIN_ESTOP_IN) == LOW) {
    if (armed) disarm(S_ESTOP | S_ESTOP_INPUT); else flags |= S_ESTOP | S_ESTOP_INPUT;
  }
  while (LINK.available()) {
    if (rxLen == sizeof(rxBuf)) {  // a full buffer always holds a complete frame (max 38 bytes)
      decode();
      if (rxLen == sizeof(rxBuf)) { rxErrors++; rxLen = 0; }  // cannot happen; be safe
    }
    rxBuf[rxLen++] = (uint8_t)LINK.read();
    lastByteUs = micros();
  }
  decode();
  if (rxLen && (micros() - lastByteUs) > 5000) rxLen = 0;  // stale partial frame
}
