// Declaration-only stand-in for the ESP8266 Arduino core's Arduino.h, written for
// `make sketch-check` from the core's documented API: just what flextrack-node.ino uses, so
// that a typo in the sketch fails to compile on a machine without the xtensa toolchain.
// Nothing here is ever linked or run.

#ifndef FLEXTRACK_DECLS_ARDUINO_H
#define FLEXTRACK_DECLS_ARDUINO_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define HIGH 0x1
#define LOW 0x0
#define INPUT 0x00
#define OUTPUT 0x01

void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t val);
int digitalRead(uint8_t pin);
unsigned long millis(void);
unsigned long micros(void);
void delay(unsigned long ms);
void yield(void);

class IPAddress {
  public:
    IPAddress();
    IPAddress(uint8_t first, uint8_t second, uint8_t third, uint8_t fourth);
    IPAddress(uint32_t address);
    uint8_t operator[](int index) const;
};

// HardwareSerial as the ESP8266 core has it (Serial = UART0, Serial1 = UART1, TX only).
class HardwareSerial {
  public:
    void begin(unsigned long baud);
    void end();
    void swap();
    size_t setRxBufferSize(size_t size);
    void updateBaudRate(unsigned long baud);
    int available();
    int read();
    size_t readBytes(uint8_t* buffer, size_t size);
    size_t readBytes(char* buffer, size_t size);
    size_t write(uint8_t c);
    size_t write(const uint8_t* buffer, size_t size);
    void flush();
    bool hasOverrun();
    size_t print(const char* s);
    size_t println(const char* s);
    size_t printf(const char* format, ...) __attribute__((format(printf, 2, 3)));
};

extern HardwareSerial Serial;
extern HardwareSerial Serial1;

class EspClass {
  public:
    uint32_t getChipId();
    uint32_t random() const;  // the hardware RNG (RANDOM_REG32)
    uint32_t getFreeHeap();
    void restart();
};

extern EspClass ESP;

#endif  // FLEXTRACK_DECLS_ARDUINO_H
