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

// Declarations (no definitions) of the part of the Arduino Due core API that pms_bridge.ino uses,
// with the Due core's signatures, so that the sketch's board layer can be compile-checked against
// the portable core with arm-none-eabi-g++ (scripts/build_firmware.sh sketch). It is not the Due
// core: nothing here is linked or run, and the real core may differ in ways this cannot show.
#ifndef PMS_ARDUINO_STUB_H
#define PMS_ARDUINO_STUB_H

#include <stddef.h>
#include <stdint.h>

#define HIGH 0x1
#define LOW 0x0
#define INPUT 0x0
#define OUTPUT 0x1
#define INPUT_PULLUP 0x2
#define CHANGE 2
#define A0 54
#define DAC0 66

void pinMode(uint32_t pin, uint32_t mode);
void digitalWrite(uint32_t pin, uint32_t val);
int digitalRead(uint32_t pin);
uint32_t analogRead(uint32_t pin);
void analogWrite(uint32_t pin, uint32_t value);
void analogReadResolution(int res);
void analogWriteResolution(int res);
uint32_t micros(void);
uint32_t millis(void);
void attachInterrupt(uint32_t pin, void (*callback)(void), uint32_t mode);
#define digitalPinToInterrupt(p) (p)
#define noInterrupts() __asm__ volatile("cpsid i")
#define interrupts() __asm__ volatile("cpsie i")
void watchdogEnable(uint32_t timeout);
void watchdogReset(void);

class UARTClass {
 public:
  void begin(unsigned long baud);
  int available(void);
  int read(void);
  size_t write(const uint8_t* buffer, size_t size);
};
class Serial_ {
 public:
  void begin(uint32_t baud);
  int available(void);
  int read(void);
  size_t write(const uint8_t* buffer, size_t size);
};
extern UARTClass Serial;
extern Serial_ SerialUSB;

#endif  // PMS_ARDUINO_STUB_H
