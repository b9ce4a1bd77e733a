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

// The simulated analog wiring between the host-built firmware and a plant simulation: a small
// file mapped by both processes (servo_fts/hw/firmware_rig.py maps the same layout). Each field
// is a naturally aligned 32-bit word written by one side only, like a wire driven by one end.
#ifndef PMS_ANALOG_BUS_H
#define PMS_ANALOG_BUS_H

#include <stdint.h>

namespace pms {

static const uint32_t ANALOG_BUS_MAGIC = 0x41534D50u;  // "PMSA" little-endian
static const uint32_t ANALOG_BUS_VERSION = 1;

struct AnalogBus {
  // written by the firmware host at start
  uint32_t magic, version;
  // inputs, written by the plant side
  float tachoV;        // V at the bridge's tacho terminal
  int32_t encCounts;   // quadrature count (used when the firmware has an encoder)
  uint32_t estopIn;    // 1 = e-stop button held
  // outputs, written by the firmware host
  uint32_t relay;      // 1 = output relay closed
  uint32_t dacCode;    // DAC0 code, 0..4095
  float pmsV;          // V at the PMS control input: the output stage model, 0 with the relay open
  uint32_t armed;      // the core's state, for tests
  uint32_t status;     // the core's status word
  uint32_t rxErrors;   // CRC + header rejections
  uint32_t hbTimeouts; // heartbeat watchdog disarms
  uint32_t nowUs;      // the firmware clock at its last loop pass
  uint32_t lastRxUs;   // firmware clock of the last valid frame
  uint32_t relayOpenUs;  // firmware clock when the relay last opened
  uint32_t loops;      // loop passes (a heartbeat of the host process itself)
  uint32_t txDropped;  // reply bytes the pty would not take
  // written by the plant side, for observers
  float plantRpm;      // the simulated motor's true speed
  uint32_t plantSteps; // plant samples simulated
  uint32_t reserved[13];
};

// The Python side (servo_fts/hw/firmware_rig.py) maps these offsets: keep the layout fixed.
static_assert(sizeof(AnalogBus) == 128, "AnalogBus layout is shared with firmware_rig.py");

}  // namespace pms

#endif  // PMS_ANALOG_BUS_H
