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

// Fuzz harness for the firmware core: a seeded generator of random and mutated frames fed into
// the real pms::Bridge (parser + state machine), in random chunks, with invariants checked after
// every chunk. Built with AddressSanitizer/UBSan when the compiler has them (build_firmware.sh).
//
//   fuzz_core --seed N --frames N     generate and check; prints one summary line, exit 0 / 1
//             [--self-check]          ...with 1 % of the resync markers broken: must exit 1
//   fuzz_core --decode                read chunks (u16 LE length + bytes) on stdin, print every
//                                     frame and the parser counters (the differential test
//                                     against the Python Decoder feeds both the same chunks)
//
// Invariants: no crash, no unbounded buffer; while disarmed the relay is open and the DAC at its
// 0 V code; the bridge never arms (no valid ARM is ever generated); every valid frame is answered
// exactly once with its SEQ; every bad unit adds to the rejection counters (CRC / header / garbage
// bytes) and gets no reply; every byte fed is accounted for (frames + garbage + pending).
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <string>
#include <vector>

#include "../pms_bridge/bridge_core.h"

namespace {

struct Rng {  // splitmix64: small, seedable, the same sequence on every machine
  uint64_t s;
  explicit Rng(uint64_t seed) : s(seed) {}
  uint64_t next() {
    uint64_t z = (s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  uint32_t below(uint32_t n) { return (uint32_t)(next() % n); }
  uint8_t byte() { return (uint8_t)next(); }
};

struct MockIO : pms::BridgeIO {
  bool relay = false;
  uint16_t dac = 0;
  std::vector<std::vector<uint8_t> > sent;
  void writeDac(uint16_t code) override { dac = code; }
  void setRelay(bool closed) override { relay = closed; }
  void send(const uint8_t* p, size_t n) override { sent.push_back(std::vector<uint8_t>(p, p + n)); }
  bool estopInput() override { return false; }
};

int fail(const char* what, uint64_t unit) {
  printf("FAIL unit %llu: %s\n", (unsigned long long)unit, what);
  return 1;
}

// A valid frame of any known TYPE except ARM (so the bridge can never be armed), payload random.
std::vector<uint8_t> validFrame(Rng& r, uint8_t seq, bool allowHello) {
  static const uint8_t types[] = {pms::T_HEARTBEAT, pms::T_SET_VOLTAGE, pms::T_ESTOP, pms::T_HELLO,
                                  pms::T_HELLO_ACK, pms::T_SAMPLE, pms::T_NAK};
  uint8_t t;
  do t = types[r.below(sizeof types)]; while (t == pms::T_HELLO && !allowHello);
  uint8_t len = (uint8_t)pms::payloadLen(t);
  uint8_t pl[pms::MAX_PAYLOAD];
  for (int i = 0; i < len; i++) pl[i] = r.byte();
  if (t == pms::T_SET_VOLTAGE && r.below(4) == 0) {  // NaN / inf patterns
    uint32_t raw = 0x7F800000u | (r.below(2) ? (uint32_t)r.below(0x800000) : 0u) | (r.below(2) ? 0x80000000u : 0u);
    memcpy(pl, &raw, 4);
  }
  if (t == pms::T_HELLO && r.below(2)) pl[0] = pms::PROTO_MAJOR;
  uint8_t f[pms::MAX_FRAME];
  size_t n = pms::encodeFrame(f, t, seq, pl, len);
  return std::vector<uint8_t>(f, f + n);
}

// Does `b` hold a frame with a valid header and CRC starting before offset `before`? (an accident
// of mutation: e.g. a frame cut one CRC byte short whose CRC high byte happens to be the SOF of
// the frame after it, 1 in 256 of such cuts; both parsers then rightly take it.)
bool holdsValidFrame(const std::vector<uint8_t>& b, size_t before) {
  for (size_t i = 0; i < before && i + pms::OVERHEAD <= b.size(); i++) {
    if (b[i] != pms::SOF) continue;
    int pl = pms::payloadLen(b[i + 2]);
    if (pl < 0 || pl != b[i + 1] || i + pms::OVERHEAD + pl > b.size()) continue;
    size_t total = pms::OVERHEAD + pl;
    uint16_t crc = (uint16_t)(b[i + total - 2] | (b[i + total - 1] << 8));
    if (pms::crc16(&b[i + 1], total - 3) == crc) return true;
  }
  return false;
}

std::vector<uint8_t> badUnit(Rng& r, uint8_t seq, const std::vector<uint8_t>& follower) {
  for (;;) {
    std::vector<uint8_t> b;
    if (r.below(4) == 0) {  // random bytes, a quarter of them SOF
      size_t n = 1 + r.below(48);
      for (size_t i = 0; i < n; i++) b.push_back(r.below(4) == 0 ? pms::SOF : r.byte());
    } else {
      b = validFrame(r, seq, true);
      if (r.below(6) == 0) b[2] = pms::T_ARM, b[1] = 0, b.resize(6);  // an ARM frame, to be broken below
      int muts = 1 + (int)r.below(3);
      for (int m = 0; m < muts && !b.empty(); m++) {
        size_t i = r.below((uint32_t)b.size());
        switch (r.below(8)) {
          case 0: b[i] ^= (uint8_t)(1u << r.below(8)); break;              // bit flip
          case 1: b[i] = r.byte(); break;                                  // byte replaced
          case 2: b.resize(i); break;                                      // truncated
          case 3: b.erase(b.begin() + (long)i); break;                     // byte lost
          case 4: b.insert(b.begin() + (long)i, r.byte()); break;          // byte inserted
          case 5: if (b.size() > 1) b[1] = r.byte(); break;                // LEN
          case 6: if (b.size() > 2) b[2] = r.byte(); break;                // TYPE
          default: b[b.size() - 1] ^= (uint8_t)(1 + r.below(255)); break;  // CRC
        }
      }
    }
    if (b.empty()) continue;
    std::vector<uint8_t> both = b;
    both.insert(both.end(), follower.begin(), follower.end());
    if (!holdsValidFrame(both, b.size())) return b;
  }
}

int runFuzz(uint64_t seed, uint64_t frames, bool selfCheck) {
  Rng r(seed);
  MockIO io;
  pms::BridgeConfig cfg = pms::defaultConfig();
  cfg.heartbeatMs = 50;
  pms::Bridge br(io, cfg);
  uint32_t now = 1000;
  br.begin(now);
  const uint16_t dac0 = br.dacCode(0.0f);
  uint64_t bytesIn = 0, okBytes = 0, valid = 0, bad = 0, chunks = 0;
  uint8_t seq = 0;
  for (uint64_t u = 0; u < frames; u++) {
    bool isBad = r.below(3) != 0;
    seq = (uint8_t)(seq + 1);
    std::vector<uint8_t> marker;  // a HEARTBEAT after each bad unit: the stream must resync on it
    uint8_t mseq = 0;
    if (isBad) {
      mseq = (uint8_t)(seq + 1);
      uint8_t f[pms::MAX_FRAME];
      size_t n = pms::encodeFrame(f, pms::T_HEARTBEAT, mseq, 0, 0);
      marker.assign(f, f + n);
    }
    std::vector<uint8_t> unit = isBad ? badUnit(r, seq, marker) : validFrame(r, seq, true);
    if (isBad) seq = mseq;
    // --self-check breaks the markers after the generator has used them: the checks must then fail.
    if (selfCheck && isBad && r.below(100) == 0) marker[marker.size() - 1] ^= 0x01;
    std::vector<uint8_t> all = unit;
    all.insert(all.end(), marker.begin(), marker.end());
    const uint32_t rejBefore = br.parser().crcErrors + br.parser().badHeaders + br.parser().garbageBytes;
    const size_t sentBefore = io.sent.size();
    // Now and then the line goes quiet right after a bad unit: its partial frame must expire.
    size_t pauseAt = (isBad && r.below(50) == 0) ? unit.size() : all.size() + 1;
    size_t off = 0;
    while (off < all.size()) {  // random chunking, time advancing a little per chunk
      if (off == pauseAt) {
        now += 20000;
        br.poll(now);
      }
      size_t n = 1 + r.below(40);
      if (n > all.size() - off) n = all.size() - off;
      if (off < pauseAt && off + n > pauseAt) n = pauseAt - off;
      now += 1 + r.below(200);
      br.poll(now);
      br.receive(&all[off], n, now);
      off += n;
      chunks++;
      if (br.armed()) return fail("the bridge armed", u);
      if (io.relay || io.dac != dac0) return fail("output driven while disarmed", u);
      if (br.parser().pending() >= pms::MAX_FRAME) return fail("parser holds a whole frame or more", u);
    }
    bytesIn += all.size();
    size_t replies = io.sent.size() - sentBefore;
    uint8_t want = isBad ? mseq : seq;
    if (replies != 1) return fail(isBad ? "bad unit answered, or marker not answered" : "valid frame not answered once", u);
    const std::vector<uint8_t>& rep = io.sent.back();
    if (rep.size() < pms::OVERHEAD || rep[3] != want) {
      for (size_t i = 0; i < all.size(); i++) printf("%02x ", all[i]);
      printf("| want %u got %u type %02x bad %d\n", want, rep[3], rep[2], (int)isBad);
      return fail("reply carries the wrong SEQ", u);
    }
    okBytes += isBad ? marker.size() : unit.size();
    if (isBad) {
      bad++;
      uint32_t rejAfter = br.parser().crcErrors + br.parser().badHeaders + br.parser().garbageBytes;
      if (rejAfter == rejBefore) return fail("bad unit not counted", u);
    } else {
      valid++;
    }
    if (bytesIn != okBytes + br.parser().garbageBytes + br.parser().pending())
      return fail("bytes not accounted for (frames + garbage + pending)", u);
  }
  const pms::Parser& p = br.parser();
  printf("OK seed %llu units %llu valid %llu bad %llu chunks %llu frames_ok %u crc_errors %u bad_headers %u "
         "garbage_bytes %u stale_partials %u naks %u\n",
         (unsigned long long)seed, (unsigned long long)frames, (unsigned long long)valid, (unsigned long long)bad,
         (unsigned long long)chunks, p.framesOk, p.crcErrors, p.badHeaders, p.garbageBytes, p.stalePartials, br.naks);
  return 0;
}

int runDecode() {
  pms::Parser p;
  std::vector<uint8_t> chunk;
  uint8_t hdr[2];
  while (fread(hdr, 1, 2, stdin) == 2) {
    size_t n = (size_t)hdr[0] | ((size_t)hdr[1] << 8);
    chunk.resize(n);
    if (n && fread(&chunk[0], 1, n, stdin) != n) return 1;
    size_t off = 0;
    while (off < n || n == 0) {
      off += p.push(n ? &chunk[off] : 0, n - off, 0);
      pms::Parser::Frame f;
      while (p.next(f)) {
        printf("F %u %u ", f.type, f.seq);
        for (int i = 0; i < f.len; i++) printf("%02x", f.payload[i]);
        printf("\n");
      }
      if (n == 0) break;
    }
  }
  printf("C %u %u %u %u %u\n", p.framesOk, p.crcErrors, p.badHeaders, p.garbageBytes, (unsigned)p.pending());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  uint64_t seed = 1, frames = 100000;
  bool selfCheck = false;
  for (int i = 1; i < argc; i++) {
    std::string a = argv[i];
    if (a == "--decode") return runDecode();
    if (a == "--self-check") {
      selfCheck = true;
      continue;
    }
    if (i + 1 >= argc) {
      fprintf(stderr, "fuzz_core: missing value for %s\n", a.c_str());
      return 2;
    }
    char* end = 0;
    unsigned long long v = strtoull(argv[++i], &end, 10);
    if (*end) {
      fprintf(stderr, "fuzz_core: %s: not a number\n", a.c_str());
      return 2;
    }
    if (a == "--seed") seed = v;
    else if (a == "--frames") frames = v;
    else {
      fprintf(stderr, "fuzz_core: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  return runFuzz(seed, frames, selfCheck);
}
