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

// The portable core of the PMS bridge firmware (see bridge_core.h). Plain C++11, no Arduino header.
#include "bridge_core.h"

#include <string.h>

namespace pms {

int payloadLen(uint8_t type) {
  switch (type) {
    case T_HELLO: return 4;
    case T_HEARTBEAT: case T_ESTOP: case T_ARM: return 0;
    case T_SET_VOLTAGE: return 4;
    case T_HELLO_ACK: return 26;
    case T_SAMPLE: return 20;
    case T_NAK: return 2;
    default: return -1;
  }
}

uint16_t crc16(const uint8_t* p, size_t n, uint16_t crc) {
  // Bitwise, no table: 38-byte frames at 1 kHz cost the SAM3X a few microseconds, and 512 bytes
  // of flash for a table would buy nothing measurable.
  while (n--) {
    crc ^= (uint16_t)((uint16_t)(*p++) << 8);
    for (int i = 0; i < 8; i++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

static void put16(uint8_t* p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static void putf(uint8_t* p, float f) {
  uint32_t v;
  memcpy(&v, &f, 4);
  put32(p, v);
}
static uint32_t get32(const uint8_t* p) {
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
// IEEE-754 single: finite unless the exponent is all ones. A bit test, not isfinite(), so that no
// compiler flag (-ffast-math) can turn the check for NaN from the wire into a constant.
static bool finiteBits(uint32_t raw) { return ((raw >> 23) & 0xFFu) != 0xFFu; }

size_t encodeFrame(uint8_t* out, uint8_t type, uint8_t seq, const uint8_t* payload, uint8_t len) {
  out[0] = SOF;
  out[1] = len;
  out[2] = type;
  out[3] = seq;
  if (len) memcpy(out + HEADER_LEN, payload, len);
  put16(out + HEADER_LEN + len, crc16(out + 1, 3 + (size_t)len));
  return OVERHEAD + len;
}

// ---------------------------------------------------------------- parser
Parser::Parser()
    : framesOk(0), crcErrors(0), badHeaders(0), garbageBytes(0), stalePartials(0), len_(0), consume_(0),
      lastRxUs_(0) {}

void Parser::drop(size_t n) {
  if (n >= len_) {
    len_ = 0;
    return;
  }
  memmove(buf_, buf_ + n, len_ - n);
  len_ -= n;
}

size_t Parser::push(const uint8_t* data, size_t n, uint32_t nowUs) {
  if (consume_) {
    drop(consume_);
    consume_ = 0;
  }
  size_t room = RX_CAPACITY - len_;
  size_t k = n < room ? n : room;
  if (k) {
    memcpy(buf_ + len_, data, k);
    len_ += k;
    lastRxUs_ = nowUs;
  }
  return k;
}

static bool headerOk(const uint8_t* h) {
  int pl = payloadLen(h[2]);
  return pl >= 0 && pl == h[1];
}

size_t Parser::completeFrameAfterHead() const {
  for (size_t i = 1; i + OVERHEAD <= len_; i++) {
    if (buf_[i] != SOF || !headerOk(buf_ + i)) continue;
    size_t total = OVERHEAD + buf_[i + 1];
    if (len_ - i < total) continue;
    uint16_t crc = (uint16_t)(buf_[i + total - 2] | (buf_[i + total - 1] << 8));
    if (crc16(buf_ + i + 1, total - 3) == crc) return i;
  }
  return 0;
}

bool Parser::next(Frame& f) {
  if (consume_) {
    drop(consume_);
    consume_ = 0;
  }
  while (len_) {
    if (buf_[0] != SOF) {
      size_t i = 0;
      while (i < len_ && buf_[i] != SOF) i++;
      garbageBytes += (uint32_t)i;
      drop(i);
      continue;
    }
    if (len_ < HEADER_LEN) return false;
    if (!headerOk(buf_)) {
      badHeaders++;
      garbageBytes++;
      drop(1);
      continue;
    }
    size_t total = OVERHEAD + buf_[1];
    if (len_ < total) {
      size_t skip = completeFrameAfterHead();
      if (skip) {  // what looked like a header was junk: a whole valid frame follows inside it
        badHeaders++;
        garbageBytes += (uint32_t)skip;
        drop(skip);
        continue;
      }
      return false;
    }
    uint16_t crc = (uint16_t)(buf_[total - 2] | (buf_[total - 1] << 8));
    if (crc16(buf_ + 1, total - 3) != crc) {
      crcErrors++;
      garbageBytes++;
      drop(1);
      continue;
    }
    f.type = buf_[2];
    f.seq = buf_[3];
    f.len = buf_[1];
    f.payload = buf_ + HEADER_LEN;
    f.raw = buf_;
    f.rawLen = total;
    framesOk++;
    consume_ = total;  // kept in place until the caller is done with it
    return true;
  }
  return false;
}

void Parser::expire(uint32_t nowUs, uint32_t maxAgeUs) {
  if (consume_) {
    drop(consume_);
    consume_ = 0;
  }
  if (len_ && (uint32_t)(nowUs - lastRxUs_) > maxAgeUs) {
    stalePartials++;
    garbageBytes += (uint32_t)len_;
    len_ = 0;
  }
}

// ---------------------------------------------------------------- configuration
BridgeConfig defaultConfig() {
  BridgeConfig c;
  c.heartbeatMs = 50;
  c.samplePeriodUs = 1000;
  c.uLimitV = 2.5f;
  c.encoderCpr = 0;
  c.staleUs = 5000;
  c.bridgeId = "PMSDUE1";
  c.adcVref = 3.3f;
  c.tachoV0 = 1.615f;  // ADC volts with the tacho input shorted (nominal network)
  c.tachoK = 0.110f;   // ADC volts per tacho volt (nominal network)
  c.adcMaxCode = 4095;
  c.dacVmin = 3.3f / 6.0f;  // the SAM3X DAC swings 1/6..5/6 of its reference
  c.dacVmax = 5.0f * 3.3f / 6.0f;
  c.outVmid = 1.65f;
  c.outG = 2.4f;
  c.dacMaxCode = 4095;
  return c;
}

// ---------------------------------------------------------------- bridge
Bridge::Bridge(BridgeIO& io, const BridgeConfig& cfg)
    : hbTimeouts(0), naks(0), duplicates(0), io_(io), cfg_(cfg), session_(false), armed_(false),
      flags_(0), commandV_(0.0f), lastRxUs_(0), nextSampleUs_(0), sampleTimeUs_(0), tachoV_(0.0f),
      encCount_(NO_ENCODER), lastReqLen_(0), lastReplyLen_(0) {}

void Bridge::begin(uint32_t nowUs) {
  io_.setRelay(false);  // output released before anything else
  writeOutput(0.0f);
  armed_ = false;
  session_ = false;
  nextSampleUs_ = nowUs;
  lastRxUs_ = nowUs;
  sampleTimeUs_ = nowUs;
}

uint16_t Bridge::dacCode(float v) const {
  float dac = cfg_.outVmid + v / cfg_.outG;
  if (dac < cfg_.dacVmin) dac = cfg_.dacVmin;
  if (dac > cfg_.dacVmax) dac = cfg_.dacVmax;
  float code = (dac - cfg_.dacVmin) / (cfg_.dacVmax - cfg_.dacVmin) * (float)cfg_.dacMaxCode + 0.5f;
  if (code < 0.0f) code = 0.0f;
  if (code > (float)cfg_.dacMaxCode) code = (float)cfg_.dacMaxCode;
  return (uint16_t)code;
}

void Bridge::writeOutput(float v) { io_.writeDac(dacCode(v)); }

void Bridge::disarm(uint16_t why) {
  io_.setRelay(false);  // PMS input tied to 0 V by the relay's NC contact, first
  armed_ = false;
  flags_ = (uint16_t)(flags_ | why);
  commandV_ = 0.0f;
  writeOutput(0.0f);
}

void Bridge::doArm() {
  commandV_ = 0.0f;
  writeOutput(0.0f);
  flags_ = (uint16_t)(flags_ & ~(S_ESTOP | S_ESTOP_INPUT | S_HB_TIMEOUT));
  armed_ = true;
  io_.setRelay(true);
}

bool Bridge::sampleDue(uint32_t nowUs) {
  if ((int32_t)(nowUs - nextSampleUs_) < 0) return false;
  nextSampleUs_ += cfg_.samplePeriodUs;
  // Far behind (a debugger halt, a host process suspended): drop the backlog, keep the period.
  if ((int32_t)(nowUs - nextSampleUs_) > (int32_t)(50 * cfg_.samplePeriodUs)) nextSampleUs_ = nowUs + cfg_.samplePeriodUs;
  return true;
}

uint32_t Bridge::usUntilSample(uint32_t nowUs) const {
  int32_t d = (int32_t)(nextSampleUs_ - nowUs);
  return d > 0 ? (uint32_t)d : 0u;
}

void Bridge::onSample(uint32_t tUs, uint16_t adcCode, int32_t encCount) {
  float adcV = (float)adcCode * (cfg_.adcVref / (float)cfg_.adcMaxCode);
  tachoV_ = (adcV - cfg_.tachoV0) / cfg_.tachoK;
  if (adcCode <= 2 || adcCode + 2 >= cfg_.adcMaxCode) flags_ = (uint16_t)(flags_ | S_ADC_OVERRANGE);
  else flags_ = (uint16_t)(flags_ & ~S_ADC_OVERRANGE);
  encCount_ = encCount;
  sampleTimeUs_ = tUs;
}

void Bridge::poll(uint32_t nowUs) {
  if (armed_ && (uint32_t)(nowUs - lastRxUs_) > (uint32_t)cfg_.heartbeatMs * 1000u) {
    hbTimeouts++;
    disarm(S_HB_TIMEOUT);
  }
  // The e-stop input latches even while disarmed: a press during a link outage must be reported.
  if (io_.estopInput()) {
    if (armed_) disarm(S_ESTOP | S_ESTOP_INPUT);
    else flags_ = (uint16_t)(flags_ | S_ESTOP | S_ESTOP_INPUT);
  }
  parser_.expire(nowUs, cfg_.staleUs);
}

void Bridge::receive(const uint8_t* data, size_t n, uint32_t nowUs) {
  while (n) {
    size_t k = parser_.push(data, n, nowUs);
    data += k;
    n -= k;
    Parser::Frame f;
    while (parser_.next(f)) {
      if (f.type != T_HELLO && f.rawLen == lastReqLen_ && memcmp(f.raw, lastReq_, f.rawLen) == 0) {
        // A retry (same SEQ and payload): answer again, do not execute twice.
        lastRxUs_ = nowUs;
        duplicates++;
        io_.send(lastReply_, lastReplyLen_);
      } else {
        memcpy(lastReq_, f.raw, f.rawLen);
        lastReqLen_ = f.rawLen;
        handle(f, nowUs);
      }
    }
  }
}

uint16_t Bridge::status() const {
  uint16_t st = flags_;
  if (armed_) st |= S_ARMED;
  if (cfg_.encoderCpr > 0) st |= S_ENCODER;
  return st;
}

void Bridge::sendFrame(uint8_t type, uint8_t seq, const uint8_t* payload, uint8_t len) {
  lastReplyLen_ = encodeFrame(lastReply_, type, seq, payload, len);
  io_.send(lastReply_, lastReplyLen_);
}

void Bridge::sendNak(uint8_t seq, uint8_t code, uint8_t reqType) {
  uint8_t p[2] = {code, reqType};
  naks++;
  sendFrame(T_NAK, seq, p, 2);
}

void Bridge::sendSample(uint8_t seq) {
  uint8_t p[20];
  put32(p, sampleTimeUs_);
  putf(p + 4, tachoV_);
  put32(p + 8, (uint32_t)(cfg_.encoderCpr > 0 ? encCount_ : NO_ENCODER));
  putf(p + 12, commandV_);
  put16(p + 16, status());
  put16(p + 18, rxErrors());
  sendFrame(T_SAMPLE, seq, p, 20);
}

void Bridge::sendHelloAck(uint8_t seq) {
  uint8_t p[26];
  memset(p, 0, sizeof p);
  p[0] = PROTO_MAJOR;
  p[1] = PROTO_MINOR;
  put16(p + 2, cfg_.encoderCpr > 0 ? 1 : 0);  // capabilities: ENCODER; never LOCKSTEP
  put16(p + 4, cfg_.heartbeatMs);
  put32(p + 6, cfg_.samplePeriodUs);
  put32(p + 10, cfg_.encoderCpr);
  putf(p + 14, cfg_.uLimitV);
  for (int i = 0; i < 8 && cfg_.bridgeId[i]; i++) p[18 + i] = (uint8_t)cfg_.bridgeId[i];
  sendFrame(T_HELLO_ACK, seq, p, 26);
}

void Bridge::handle(const Parser::Frame& f, uint32_t nowUs) {
  lastRxUs_ = nowUs;
  switch (f.type) {
    case T_HELLO:
      disarm(0);
      // A new session forgets the host's own ESTOP (the host sends one on every link loss) but
      // not the e-stop input: S_ESTOP_INPUT (and with it S_ESTOP) stays until an accepted ARM,
      // so the host sees an operator stop that happened while it was away.
      flags_ = (uint16_t)(flags_ & ~S_ESTOP);
      if (flags_ & S_ESTOP_INPUT) flags_ = (uint16_t)(flags_ | S_ESTOP);
      if (f.payload[0] != PROTO_MAJOR) {
        session_ = false;
        sendNak(f.seq, NAK_VERSION, f.type);
        return;
      }
      session_ = true;
      sendHelloAck(f.seq);
      return;
    case T_ESTOP:
      disarm(S_ESTOP);
      break;
    case T_HEARTBEAT:
      break;
    case T_ARM:
      if (!session_) {
        sendNak(f.seq, NAK_NO_SESSION, f.type);
        return;
      }
      // The pin itself, not the last poll(): a press an instant before the ARM must refuse it.
      if (io_.estopInput()) {  // the button is held: refuse, and record the press now
        flags_ = (uint16_t)(flags_ | S_ESTOP | S_ESTOP_INPUT);
        sendNak(f.seq, NAK_BAD_VALUE, f.type);
        return;
      }
      doArm();
      break;
    case T_SET_VOLTAGE: {
      if (!session_) {
        sendNak(f.seq, NAK_NO_SESSION, f.type);
        return;
      }
      uint32_t raw = get32(f.payload);
      if (!finiteBits(raw)) {
        commandV_ = 0.0f;
        writeOutput(0.0f);
        sendNak(f.seq, NAK_BAD_VALUE, f.type);
        return;
      }
      float v;
      memcpy(&v, &raw, 4);
      if (v > cfg_.uLimitV || v < -cfg_.uLimitV) {
        flags_ = (uint16_t)(flags_ | S_CLAMPED);
        v = v > 0 ? cfg_.uLimitV : -cfg_.uLimitV;
      } else {
        flags_ = (uint16_t)(flags_ & ~S_CLAMPED);
      }
      if (armed_) {
        commandV_ = v;
        writeOutput(v);
      }
      break;
    }
    default:  // a known TYPE that is not a request (a reply sent back at the bridge)
      sendNak(f.seq, NAK_UNKNOWN_TYPE, f.type);
      return;
  }
  sendSample(f.seq);
}

}  // namespace pms
