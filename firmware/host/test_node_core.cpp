// Unit tests of flextrack::NodeCore with a tiny assert harness (no framework).
// Run: make -C firmware/host test. The last line is "N passed, M failed".

#include "node_core.h"

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>
#include <vector>

using flextrack::Config;
using flextrack::DatagramResult;
using flextrack::NodeCore;
using flextrack::Peer;
using flextrack::UartWrite;
using Bytes = std::vector<uint8_t>;

namespace {

int g_passed = 0;
int g_failed = 0;
bool g_current_ok = true;

#define CHECK(cond)                                                              \
    do {                                                                         \
        if (!(cond)) {                                                           \
            std::printf("  FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);        \
            g_current_ok = false;                                                \
            return;                                                              \
        }                                                                        \
    } while (0)

#define CHECK_EQ(a, b)                                                                         \
    do {                                                                                       \
        auto va_ = (a);                                                                        \
        auto vb_ = (b);                                                                        \
        if (!(va_ == vb_)) {                                                                   \
            std::printf("  FAIL %s:%d: %s == %s (%lld vs %lld)\n", __FILE__, __LINE__, #a, #b, \
                        static_cast<long long>(va_), static_cast<long long>(vb_));             \
            g_current_ok = false;                                                              \
            return;                                                                            \
        }                                                                                      \
    } while (0)

void run(const char* name, void (*fn)()) {
    g_current_ok = true;
    fn();
    if (g_current_ok) {
        ++g_passed;
        std::printf("ok   %s\n", name);
    } else {
        ++g_failed;
        std::printf("FAIL %s\n", name);
    }
}

// ------------------------------------------------------------------------------------------------
// Helpers.

const Peer kService(0x7F000001u, 40000);  // 127.0.0.1:40000
const Peer kTool(0x7F000001u, 40001);

Bytes frame(uint8_t type, int16_t a, int16_t b, int16_t c, int16_t d) {
    Bytes f(11);
    f[0] = 0x55;
    f[1] = type;
    int16_t v[4] = {a, b, c, d};
    for (int i = 0; i < 4; ++i) {
        f[2 + 2 * i] = static_cast<uint8_t>(v[i] & 0xFF);
        f[3 + 2 * i] = static_cast<uint8_t>((static_cast<uint16_t>(v[i]) >> 8) & 0xFF);
    }
    f[10] = NodeCore::checksum(f.data(), 10);
    return f;
}

int16_t field(const uint8_t* f, int i) {
    return static_cast<int16_t>(f[2 + 2 * i] | (f[3 + 2 * i] << 8));
}

// One cycle of the given types, every frame carrying the sample number in D3 (and D0).
Bytes cycle(const std::vector<uint8_t>& types, int sample) {
    Bytes out;
    for (uint8_t t : types) {
        Bytes f = frame(t, static_cast<int16_t>(sample), static_cast<int16_t>(t), 7,
                        static_cast<int16_t>(sample));
        out.insert(out.end(), f.begin(), f.end());
    }
    return out;
}

void append(Bytes& a, const Bytes& b) { a.insert(a.end(), b.begin(), b.end()); }

void feed(NodeCore& core, const Bytes& b, uint32_t now = 0) { core.feed_uart(b.data(), b.size(), now); }

Bytes query(NodeCore& core, uint32_t now = 0, const Peer& from = kService) {
    uint8_t q = 0x00;
    uint8_t out[flextrack::kMaxReply];
    DatagramResult r = core.handle_datagram(&q, 1, from, now, out, sizeof out);
    return Bytes(out, out + r.reply_len);
}

Bytes datagram(NodeCore& core, const Bytes& in, uint32_t now = 0, const Peer& from = kTool,
               DatagramResult* res = nullptr) {
    uint8_t out[flextrack::kMaxReply];
    DatagramResult r = core.handle_datagram(in.data(), in.size(), from, now, out, sizeof out);
    if (res) *res = r;
    return Bytes(out, out + r.reply_len);
}

// All UART writes due at `now` (bytes only).
Bytes drain_uart(NodeCore& core, uint32_t now, std::vector<uint32_t>* bauds = nullptr) {
    Bytes out;
    UartWrite w;
    while (core.poll_uart(now, &w)) {
        if (w.len) out.insert(out.end(), w.data, w.data + w.len);
        if (w.baud_after && bauds) bauds->push_back(w.baud_after);
    }
    return out;
}

// Garbage that contains no header byte (a random 0x55 + type + matching SUM would be a real,
// if rare, false frame).
Bytes garbage(uint32_t seed, size_t n) {
    Bytes g;
    uint32_t x = seed | 1;
    for (size_t i = 0; i < n; ++i) {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        uint8_t b = static_cast<uint8_t>(x >> 24);
        g.push_back(b == 0x55 ? 0x54 : b);
    }
    return g;
}

uint32_t rnd(uint32_t& x) {
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return x;
}

// A reply is well formed: whole frames, valid sums, increasing streamed types, one sample.
// Returns the sample number, or -1 if malformed or mixed.
int reply_sample(const Bytes& r) {
    if (r.empty() || r.size() % 11 != 0) return -1;
    int sample = -2;
    int last_type = -1;
    for (size_t k = 0; k < r.size(); k += 11) {
        const uint8_t* f = &r[k];
        if (f[0] != 0x55 || NodeCore::checksum(f, 10) != f[10]) return -1;
        if (f[1] < 0x50 || f[1] > 0x5A || f[1] <= last_type) return -1;
        last_type = f[1];
        int s = field(f, 3);
        if (sample == -2) sample = s;
        if (s != sample || field(f, 0) != s) return -1;
    }
    return sample;
}

const std::vector<uint8_t> kTimeQuat = {0x50, 0x59};
const std::vector<uint8_t> kQuatOnly = {0x59};
const std::vector<uint8_t> kAccGyroAngleQuat = {0x51, 0x52, 0x53, 0x59};

// ------------------------------------------------------------------------------------------------
// Frames.

void test_identity_quaternion_bytes() {
    Bytes f = frame(0x59, 0x7FFF, 0, 0, 0);
    uint8_t sum = static_cast<uint8_t>(0x55 + 0x59 + 0xFF + 0x7F);
    Bytes want = {0x55, 0x59, 0xFF, 0x7F, 0, 0, 0, 0, 0, 0, sum};
    CHECK(f == want);
    // The datasheet-layout angle frame of the Rust codec's test: SUM 0x07.
    Bytes angle = {0x55, 0x53, 0x0C, 0x00, 0xF9, 0xFF, 0xEE, 0xFD, 0x26, 0x4A, 0x07};
    CHECK_EQ(NodeCore::checksum(angle.data(), 10), 0x07);
}

void test_split_at_every_byte_boundary() {
    Bytes stream = garbage(7, 5);
    for (int s = 0; s < 4; ++s) {
        append(stream, cycle(kAccGyroAngleQuat, s));
        append(stream, garbage(11 + s, s % 3));
    }
    for (size_t cut = 0; cut <= stream.size(); ++cut) {
        NodeCore core;
        core.feed_uart(stream.data(), cut, 0);
        core.feed_uart(stream.data() + cut, stream.size() - cut, 0);
        CHECK_EQ(core.counter(flextrack::kFramesAccepted), 16u);
        CHECK_EQ(core.counter(flextrack::kBadChecksums), 0u);
    }
    // Byte by byte, without garbage: every cycle but the first is served, the latest wins.
    Bytes clean;
    for (int s = 0; s < 5; ++s) append(clean, cycle(kAccGyroAngleQuat, s));
    NodeCore core;
    for (size_t i = 0; i < clean.size(); ++i) core.feed_uart(&clean[i], 1, 0);
    Bytes r = query(core);
    CHECK_EQ(reply_sample(r), 4);
    CHECK_EQ(r.size(), 44u);
    CHECK(Bytes(clean.end() - 44, clean.end()) == r);
}

void test_garbage_before_and_between_frames() {
    NodeCore core;
    Bytes stream = garbage(3, 17);
    size_t junk = 17;
    for (int s = 0; s < 6; ++s) {
        append(stream, cycle(kTimeQuat, s));
        Bytes g = garbage(100 + s, 3 + s);
        junk += g.size();
        // Garbage between two frames of one cycle damages that cycle: keep it between cycles.
        append(stream, g);
    }
    append(stream, cycle(kTimeQuat, 6));
    append(stream, cycle(kTimeQuat, 7));
    feed(core, stream);
    CHECK_EQ(core.counter(flextrack::kFramesAccepted), 16u);
    CHECK_EQ(core.counter(flextrack::kSkippedBytes), static_cast<uint32_t>(junk));
    CHECK_EQ(reply_sample(query(core)), 7);
    // Garbage inside a cycle: that cycle is dropped, the previous one is still served.
    Bytes c8 = cycle(kTimeQuat, 8);
    Bytes bad(c8.begin(), c8.begin() + 11);
    append(bad, garbage(9, 4));
    bad.insert(bad.end(), c8.begin() + 11, c8.end());
    feed(core, bad);
    CHECK_EQ(reply_sample(query(core)), 7);
    feed(core, cycle(kTimeQuat, 9));
    CHECK_EQ(reply_sample(query(core)), 9);
}

void test_false_header_inside_garbage() {
    NodeCore core;
    Bytes good = frame(0x59, 100, 200, 300, 400);
    Bytes stream = {0x55, 0x59, 0x01, 0x02};  // header + known type, cut short
    append(stream, good);
    stream.push_back(0x55);
    append(stream, good);
    feed(core, stream);
    CHECK_EQ(core.counter(flextrack::kFramesAccepted), 2u);
    CHECK(core.counter(flextrack::kBadChecksums) >= 1u);
}

void test_unknown_type_is_counted() {
    NodeCore core;
    Bytes f = frame(0x5E, 1, 2, 3, 4);
    feed(core, f);
    CHECK_EQ(core.counter(flextrack::kFramesAccepted), 0u);
    CHECK_EQ(core.counter(flextrack::kUnknownTypes), 1u);
}

void test_bad_checksum_never_reaches_a_reply() {
    NodeCore core;
    for (int s = 0; s < 3; ++s) feed(core, cycle(kTimeQuat, s));
    CHECK_EQ(reply_sample(query(core)), 2);
    Bytes c3 = cycle(kTimeQuat, 3);
    c3[11 + 10] ^= 0x01;  // the quaternion's SUM
    feed(core, c3);
    CHECK_EQ(core.counter(flextrack::kBadChecksums), 1u);
    Bytes r = query(core);
    CHECK_EQ(reply_sample(r), 2);
    for (size_t k = 0; k < r.size(); k += 11) CHECK(NodeCore::checksum(&r[k], 10) == r[k + 10]);
    // Corrupt a data byte (the SUM no longer matches) of the first frame of a cycle.
    Bytes c4 = cycle(kTimeQuat, 4);
    c4[5] ^= 0x40;
    feed(core, c4);
    CHECK_EQ(core.counter(flextrack::kBadChecksums), 2u);
    r = query(core);
    CHECK(reply_sample(r) == 2 || reply_sample(r) == 4);
    // The damaged frame's bytes never appear.
    CHECK(std::search(r.begin(), r.end(), c4.begin(), c4.begin() + 11) == r.end());
    feed(core, cycle(kTimeQuat, 5));
    feed(core, cycle(kTimeQuat, 6));
    CHECK_EQ(reply_sample(query(core)), 6);
}

// ------------------------------------------------------------------------------------------------
// Cycles.

void test_query_before_any_complete_set() {
    NodeCore core;
    CHECK(query(core).empty());
    CHECK_EQ(core.counter(flextrack::kQueriesUnanswered), 1u);
    // The first cycle heard is never served: it may have begun before the node listened.
    feed(core, cycle(kTimeQuat, 0));
    CHECK(query(core).empty());
    // The second cycle completes when its quaternion arrives (the type that ended the first).
    Bytes c1 = cycle(kTimeQuat, 1);
    feed(core, Bytes(c1.begin(), c1.begin() + 11));
    CHECK(query(core).empty());
    feed(core, Bytes(c1.begin() + 11, c1.end()));
    CHECK_EQ(reply_sample(query(core)), 1);
    CHECK_EQ(core.counter(flextrack::kQueriesUnanswered), 3u);
    CHECK_EQ(core.counter(flextrack::kQueries), 4u);
}

void test_quaternion_only_stream() {
    NodeCore core;
    feed(core, cycle(kQuatOnly, 0));
    CHECK(query(core).empty());
    for (int s = 1; s < 20; ++s) {
        feed(core, cycle(kQuatOnly, s));
        Bytes r = query(core);
        CHECK_EQ(r.size(), 11u);
        CHECK_EQ(reply_sample(r), s);
    }
    CHECK_EQ(core.counter(flextrack::kSetsCompleted), 19u);
    CHECK_EQ(core.counter(flextrack::kCyclesDropped), 1u);
}

void test_time_quaternion_stream() {
    NodeCore core;
    feed(core, cycle(kTimeQuat, 0));
    for (int s = 1; s < 10; ++s) {
        Bytes c = cycle(kTimeQuat, s);
        // Half-way through a cycle the previous one is served.
        feed(core, Bytes(c.begin(), c.begin() + 16));
        if (s > 1) CHECK_EQ(reply_sample(query(core)), s - 1);
        feed(core, Bytes(c.begin() + 16, c.end()));
        Bytes r = query(core);
        CHECK_EQ(r.size(), 22u);
        CHECK_EQ(r[1], 0x50);
        CHECK_EQ(r[12], 0x59);
        CHECK_EQ(reply_sample(r), s);
        CHECK(r == c);
    }
}

void test_reply_is_the_sensor_bytes_in_type_order() {
    NodeCore core;
    Bytes last;
    for (int s = 0; s < 3; ++s) {
        last = Bytes();
        append(last, frame(0x51, 10, -20, 2048, 3131));
        append(last, frame(0x52, 1, 2, 3, 330));
        append(last, frame(0x53, 12, -7, -530, 0x4A26));
        append(last, frame(0x59, static_cast<int16_t>(16384 + s), -16384, 8192, 4096));
        feed(core, last);
    }
    CHECK(query(core) == last);
}

// Damage: drop byte ranges (never a whole number of frames: real losses are byte-level),
// flip bytes, insert garbage.
void damage_stream(Bytes& stream, uint32_t& x) {
    for (int k = 0; k < 6; ++k) {
        size_t at = rnd(x) % (stream.size() - 40);
        size_t n = 1 + rnd(x) % 30;
        if (n % 11 == 0) ++n;
        stream.erase(stream.begin() + static_cast<long>(at), stream.begin() + static_cast<long>(at + n));
    }
    for (int k = 0; k < 4; ++k) stream[rnd(x) % stream.size()] ^= static_cast<uint8_t>(1 + rnd(x) % 255);
    for (int k = 0; k < 4; ++k) {
        Bytes g = garbage(rnd(x), 1 + rnd(x) % 8);
        size_t at = rnd(x) % stream.size();
        stream.insert(stream.begin() + static_cast<long>(at), g.begin(), g.end());
    }
}

// Whether `stream` holds damage that no decoder of this protocol can see, which the cycle
// test leaves out by drawing the damage again:
// - a false frame: the head of a damaged frame and bytes after it whose 8-bit SUM happens to
//   match (about 1 in 256 damaged frames);
// - a loss of exactly whole frames (two erasures can add up to that) with nothing rejected
//   around it, so that two frames that were not adjacent follow each other cleanly.
// `genuine` maps each original frame to its position in the clean stream.
bool undetectable_damage(const Bytes& stream, const std::map<Bytes, long>& genuine) {
    size_t i = 0;
    long prev = -1;
    bool skipped = true;
    while (i + 11 <= stream.size()) {
        const uint8_t* p = &stream[i];
        if (p[0] == 0x55 && NodeCore::known_type(p[1]) && NodeCore::checksum(p, 10) == p[10]) {
            auto it = genuine.find(Bytes(p, p + 11));
            if (it == genuine.end()) return true;
            if (!skipped && it->second != prev + 1) return true;
            prev = it->second;
            skipped = false;
            i += 11;
        } else {
            skipped = true;
            ++i;
        }
    }
    return false;
}

// Every query at every byte of a stream with random losses and corruption: a reply never
// mixes two samples, never holds a bad frame, is never short of a type, and the served sample
// never goes backwards.
void test_reply_never_mixes_two_cycles() {
    uint32_t x = 12345;
    for (int trial = 0; trial < 60; ++trial) {
        const std::vector<uint8_t>& types = trial % 3 == 0 ? kQuatOnly
                                          : trial % 3 == 1 ? kTimeQuat
                                                           : kAccGyroAngleQuat;
        Bytes clean;
        std::map<Bytes, long> genuine;
        for (int s = 0; s < 60; ++s) append(clean, cycle(types, s));
        for (size_t k = 0; k < clean.size(); k += 11)
            genuine[Bytes(clean.begin() + static_cast<long>(k), clean.begin() + static_cast<long>(k + 11))] =
                static_cast<long>(k / 11);
        Bytes stream;
        do {
            stream = clean;
            damage_stream(stream, x);
        } while (undetectable_damage(stream, genuine));
        NodeCore core;
        int last = -1;
        size_t pos = 0;
        while (pos < stream.size()) {
            size_t n = 1 + rnd(x) % 13;
            if (n > stream.size() - pos) n = stream.size() - pos;
            core.feed_uart(&stream[pos], n, 0);
            pos += n;
            Bytes r = query(core);
            if (r.empty()) continue;
            int s = reply_sample(r);
            CHECK(s >= 0);
            CHECK(s >= last);
            CHECK_EQ(r.size(), types.size() * 11);
            last = s;
        }
        CHECK(last >= 50);
    }
}

// A loss that takes the end of one cycle and the start of the next would join them: the
// damage it leaves drops the cycle instead.
void test_lost_end_and_start_do_not_join_two_cycles() {
    NodeCore core;
    for (int s = 0; s < 3; ++s) feed(core, cycle(kAccGyroAngleQuat, s));
    CHECK_EQ(reply_sample(query(core)), 2);
    Bytes c3 = cycle(kAccGyroAngleQuat, 3);
    Bytes c4 = cycle(kAccGyroAngleQuat, 4);
    Bytes joined(c3.begin(), c3.begin() + 11 + 5);  // 0x51 of sample 3, half its 0x52
    joined.insert(joined.end(), c4.begin() + 11 + 11 + 3, c4.end());  // the rest of 0x53 of 4, 0x59
    feed(core, joined);
    Bytes r = query(core);
    CHECK_EQ(reply_sample(r), 2);
    CHECK(core.counter(flextrack::kCyclesDropped) >= 1u);
    feed(core, cycle(kAccGyroAngleQuat, 5));
    CHECK_EQ(reply_sample(query(core)), 5);
}

// Garbage between every two cycles from the start (a noisy idle line): the node learns the
// cycle's shape from repeated cycles and serves; so it does after the RSW register changes.
void test_damage_before_every_cycle_does_not_lock_out() {
    NodeCore core;
    int served = -1;
    for (int s = 0; s < 12; ++s) {
        feed(core, garbage(50 + s, 3));
        feed(core, cycle(kTimeQuat, s));
        Bytes r = query(core);
        if (!r.empty()) {
            CHECK_EQ(r.size(), 22u);
            CHECK_EQ(reply_sample(r), s);
            if (served < 0) served = s;
        }
    }
    CHECK(served >= 0 && served <= 5);
    // Now quaternion only, still with garbage before every cycle.
    int served_quat = -1;
    for (int s = 12; s < 40; ++s) {
        feed(core, garbage(50 + s, 3));
        feed(core, cycle(kQuatOnly, s));
        Bytes r = query(core);
        CHECK(!r.empty());
        int got = reply_sample(r);
        CHECK(got >= 0);
        if (got == s && served_quat < 0) served_quat = s;
    }
    CHECK(served_quat >= 12 && served_quat <= 22);
    CHECK_EQ(reply_sample(query(core)), 39);
}

void test_output_content_changes() {
    NodeCore core;
    for (int s = 0; s < 3; ++s) feed(core, cycle(kAccGyroAngleQuat, s));
    CHECK_EQ(query(core).size(), 44u);
    // RSW now time + quaternion: the first short cycle completes when the next one starts.
    feed(core, cycle(kTimeQuat, 3));
    feed(core, cycle(kTimeQuat, 4));
    Bytes r = query(core);
    CHECK(reply_sample(r) == 3 || reply_sample(r) == 4);
    CHECK_EQ(r.size(), 22u);
    feed(core, cycle(kTimeQuat, 5));
    CHECK_EQ(reply_sample(query(core)), 5);
    // Quaternion only.
    feed(core, cycle(kQuatOnly, 6));
    feed(core, cycle(kQuatOnly, 7));
    r = query(core);
    CHECK_EQ(r.size(), 11u);
    CHECK_EQ(reply_sample(r), 7);
    // More types again: served once the cycle is extended to them.
    feed(core, cycle(kAccGyroAngleQuat, 8));
    feed(core, cycle(kAccGyroAngleQuat, 9));
    r = query(core);
    CHECK_EQ(reply_sample(r), 9);
    CHECK_EQ(r.size(), 44u);
    CHECK_EQ(core.latest_types(), 0x020E);
}

void test_overrun_and_reset_drop_the_cycle() {
    NodeCore core;
    for (int s = 0; s < 3; ++s) feed(core, cycle(kTimeQuat, s));
    Bytes c3 = cycle(kTimeQuat, 3);
    feed(core, Bytes(c3.begin(), c3.begin() + 11));
    core.uart_overrun(0);
    feed(core, Bytes(c3.begin() + 11, c3.end()));
    CHECK_EQ(reply_sample(query(core)), 2);
    CHECK_EQ(core.counter(flextrack::kUartOverruns), 1u);
    // A reset forgets a half frame; the next cycle is untrusted, the one after is served.
    Bytes c4 = cycle(kTimeQuat, 4);
    feed(core, Bytes(c4.begin(), c4.begin() + 15));
    core.uart_reset(0);
    feed(core, cycle(kTimeQuat, 5));
    CHECK_EQ(reply_sample(query(core)), 2);
    feed(core, cycle(kTimeQuat, 6));
    CHECK_EQ(reply_sample(query(core)), 6);
}

void test_stale_sets_are_not_served() {
    Config cfg;
    cfg.stale_after_ms = 500;
    NodeCore core(cfg, 0);
    feed(core, cycle(kQuatOnly, 0), 0);
    feed(core, cycle(kQuatOnly, 1), 10);
    CHECK_EQ(reply_sample(query(core, 510)), 1);
    CHECK(query(core, 511).empty());
    feed(core, cycle(kQuatOnly, 2), 600);
    CHECK_EQ(reply_sample(query(core, 601)), 2);
}

void test_repeats_and_fresh_counts() {
    NodeCore core;
    feed(core, cycle(kQuatOnly, 0));
    for (int s = 1; s <= 4; ++s) feed(core, cycle(kQuatOnly, s));
    CHECK_EQ(core.status_field(flextrack::kStatusFreshSinceQuery, 0), 4u);
    query(core);
    CHECK_EQ(core.status_field(flextrack::kStatusFreshSinceQuery, 0), 0u);
    query(core);
    CHECK_EQ(core.counter(flextrack::kRepeatReplies), 1u);
    feed(core, cycle(kQuatOnly, 5));
    query(core);
    CHECK_EQ(core.counter(flextrack::kRepeatReplies), 1u);
    CHECK_EQ(core.status_field(flextrack::kStatusFramesInSet, 0), 1u);
}

// ------------------------------------------------------------------------------------------------
// Commands.

void test_one_command_is_forwarded_verbatim() {
    NodeCore core;
    Bytes cmd = {0xFF, 0xAA, 0x02, 0x0E, 0x02};
    DatagramResult r;
    Bytes reply = datagram(core, cmd, 0, kTool, &r);
    CHECK(reply.empty());
    CHECK(r.kind == DatagramResult::kCommands);
    CHECK_EQ(r.commands_queued, 1u);
    CHECK(drain_uart(core, 0) == cmd);
    CHECK_EQ(core.counter(flextrack::kCommandsForwarded), 1u);
    CHECK_EQ(core.counter(flextrack::kUartBytesOut), 5u);
    CHECK(drain_uart(core, 100).empty());
}

void test_several_commands_are_paced_in_order() {
    NodeCore core;  // command gap 2 ms
    Bytes cmds = {0xFF, 0xAA, 0x69, 0x88, 0xB5, 0xFF, 0xAA, 0x02, 0x00, 0x02,
                  0xFF, 0xAA, 0x03, 0x0B, 0x00, 0xFF, 0xAA, 0x00, 0x00, 0x00};
    datagram(core, cmds, 0);
    Bytes out = drain_uart(core, 0);
    CHECK(out == Bytes(cmds.begin(), cmds.begin() + 5));
    CHECK_EQ(core.ms_until_due(1), 1u);
    CHECK(drain_uart(core, 1).empty());
    append(out, drain_uart(core, 2));
    CHECK_EQ(out.size(), 10u);
    append(out, drain_uart(core, 4));
    append(out, drain_uart(core, 6));
    CHECK(out == cmds);
    // Without a gap they all leave at once.
    Config cfg;
    cfg.command_gap_ms = 0;
    NodeCore fast(cfg);
    datagram(fast, cmds, 0);
    CHECK(drain_uart(fast, 0) == cmds);
}

void test_ragged_tail_is_refused() {
    NodeCore core;
    Bytes d = {0xFF, 0xAA, 0x02, 0x0E, 0x02, 0xFF, 0xAA, 0x03};
    DatagramResult r;
    CHECK(datagram(core, d, 0, kTool, &r).empty());
    CHECK_EQ(r.commands_queued, 1u);
    CHECK(drain_uart(core, 0) == Bytes(d.begin(), d.begin() + 5));
    CHECK_EQ(core.counter(flextrack::kCmdDatagramsRagged), 1u);
    CHECK_EQ(core.counter(flextrack::kCmdBytesRefused), 3u);
    // A chunk that is no command ends the datagram.
    Bytes e = {0xFF, 0xAA, 0x00, 0x00, 0x00, 0x00, 0x11, 0x22, 0x33, 0x44, 0xFF, 0xAA, 0x00, 0xFF, 0x00};
    datagram(core, e, 10, kTool, &r);
    CHECK_EQ(r.commands_queued, 1u);
    CHECK(drain_uart(core, 10) == Bytes(e.begin(), e.begin() + 5));
    CHECK_EQ(core.counter(flextrack::kCmdBytesRefused), 13u);
    // Two bytes FF AA alone: a command datagram with nothing to forward.
    datagram(core, Bytes{0xFF, 0xAA}, 20, kTool, &r);
    CHECK(r.kind == DatagramResult::kCommands);
    CHECK_EQ(r.commands_queued, 0u);
    CHECK_EQ(core.counter(flextrack::kQueries), 0u);
}

void test_command_queue_overflow_is_counted() {
    NodeCore core;
    Bytes many;
    for (size_t i = 0; i < flextrack::kCommandQueue + 3; ++i) append(many, Bytes{0xFF, 0xAA, 0x27, 0x02, 0x00});
    DatagramResult r;
    datagram(core, many, 0, kTool, &r);
    CHECK_EQ(r.commands_queued, flextrack::kCommandQueue);
    CHECK_EQ(core.counter(flextrack::kCmdBytesRefused), 15u);
    CHECK_EQ(core.counter(flextrack::kCmdDatagramsRagged), 0u);
}

void test_register_read_reply_goes_to_the_reader() {
    NodeCore core;
    for (int s = 0; s < 3; ++s) feed(core, cycle(kTimeQuat, s));
    datagram(core, Bytes{0xFF, 0xAA, 0x27, 0x02, 0x00}, 100, kTool);
    CHECK_EQ(drain_uart(core, 100).size(), 5u);
    // The sensor answers in the middle of a cycle: the cycle is not broken by it.
    Bytes c3 = cycle(kTimeQuat, 3);
    Bytes reg = frame(0x5F, 0x0204, 0x000B, 0x0006, 0);
    feed(core, Bytes(c3.begin(), c3.begin() + 11), 103);
    feed(core, reg, 103);
    feed(core, Bytes(c3.begin() + 11, c3.end()), 104);
    uint8_t out[flextrack::kMaxReply];
    Peer to;
    size_t n = core.poll_send(104, out, sizeof out, &to);
    CHECK(Bytes(out, out + n) == reg);
    CHECK_EQ(to.ip, kTool.ip);
    CHECK_EQ(to.port, kTool.port);
    CHECK_EQ(core.poll_send(104, out, sizeof out, &to), 0u);
    Bytes r = query(core, 105);
    CHECK_EQ(reply_sample(r), 3);  // a clean reply, the 0x5F not in it
    CHECK_EQ(core.counter(flextrack::kRegisterReplies), 1u);
    // Two reads: both replies in one datagram when they arrive together.
    datagram(core, Bytes{0xFF, 0xAA, 0x27, 0x03, 0x00, 0xFF, 0xAA, 0x27, 0x04, 0x00}, 200, kTool);
    Bytes two = frame(0x5F, 0x000B, 6, 0, 0);
    append(two, frame(0x5F, 6, 0, 0, 0));
    feed(core, two, 210);
    n = core.poll_send(210, out, sizeof out, &to);
    CHECK(Bytes(out, out + n) == two);
    // A 0x5F nobody asked for recently is dropped.
    feed(core, reg, 5000);
    CHECK_EQ(core.poll_send(5000, out, sizeof out, &to), 0u);
    CHECK_EQ(core.counter(flextrack::kRegisterDropped), 1u);
    NodeCore fresh;
    feed(fresh, reg, 0);
    CHECK_EQ(fresh.poll_send(0, out, sizeof out, &to), 0u);
    CHECK_EQ(fresh.counter(flextrack::kRegisterDropped), 1u);
}

void test_node_follows_a_baud_write_after_unlock() {
    NodeCore core;
    // Without an unlock the sensor ignores the write, and the node does not follow.
    datagram(core, Bytes{0xFF, 0xAA, 0x04, 0x02, 0x00}, 0);
    std::vector<uint32_t> bauds;
    drain_uart(core, 0, &bauds);
    CHECK(bauds.empty());
    CHECK_EQ(core.uart_baud(), 115200u);
    // Unlock, BAUD 9600, unlock, save: the node switches right after the BAUD write.
    Bytes cmds = {0xFF, 0xAA, 0x69, 0x88, 0xB5, 0xFF, 0xAA, 0x04, 0x02, 0x00,
                  0xFF, 0xAA, 0x69, 0x88, 0xB5, 0xFF, 0xAA, 0x00, 0x00, 0x00};
    datagram(core, cmds, 100);
    UartWrite w;
    CHECK(core.poll_uart(100, &w) && w.len == 5 && w.baud_after == 0);
    CHECK(core.poll_uart(102, &w) && w.len == 5 && w.data[2] == 0x04 && w.baud_after == 9600);
    CHECK_EQ(core.uart_baud(), 9600u);
    CHECK(core.poll_uart(104, &w) && w.baud_after == 0);
    CHECK(core.poll_uart(106, &w) && w.data[2] == 0x00 && w.baud_after == 0);
    CHECK_EQ(core.counter(flextrack::kBaudChanges), 1u);
    // Long after the unlock: not followed.
    datagram(core, Bytes{0xFF, 0xAA, 0x04, 0x06, 0x00}, 20000);
    bauds.clear();
    drain_uart(core, 20000, &bauds);
    CHECK(bauds.empty());
}

void test_autobaud_hunts_when_silent() {
    Config cfg;
    cfg.autobaud = true;
    cfg.uart_baud = 115200;
    NodeCore core(cfg, 0);
    std::vector<uint32_t> bauds;
    drain_uart(core, 2999, &bauds);
    CHECK(bauds.empty());
    CHECK_EQ(core.ms_until_due(2999), 1u);
    drain_uart(core, 3000, &bauds);
    CHECK_EQ(bauds.size(), 1u);
    CHECK_EQ(bauds[0], 9600u);
    drain_uart(core, 4499, &bauds);
    CHECK_EQ(bauds.size(), 1u);
    drain_uart(core, 4500, &bauds);
    CHECK_EQ(bauds.size(), 2u);
    CHECK_EQ(bauds[1], 230400u);
    // Frames arrive: hunting stops.
    feed(core, cycle(kQuatOnly, 0), 5000);
    drain_uart(core, 7999, &bauds);
    CHECK_EQ(bauds.size(), 2u);
    feed(core, cycle(kQuatOnly, 1), 7000);
    drain_uart(core, 9999, &bauds);
    CHECK_EQ(bauds.size(), 2u);
    drain_uart(core, 10000, &bauds);
    CHECK_EQ(bauds.size(), 3u);
}

// ------------------------------------------------------------------------------------------------
// Node-level commands.

const Bytes kPrefix = {0xFE, 'F', 'T'};

Bytes node_cmd(std::initializer_list<uint8_t> rest) {
    Bytes b = kPrefix;
    b.insert(b.end(), rest.begin(), rest.end());
    return b;
}

uint32_t u32_at(const Bytes& b, size_t at) {
    return static_cast<uint32_t>(b[at]) | (static_cast<uint32_t>(b[at + 1]) << 8) |
           (static_cast<uint32_t>(b[at + 2]) << 16) | (static_cast<uint32_t>(b[at + 3]) << 24);
}

void test_version() {
    Config cfg;
    cfg.platform = "test";
    NodeCore core(cfg);
    DatagramResult r;
    Bytes v = datagram(core, node_cmd({'V'}), 0, kTool, &r);
    CHECK(r.kind == DatagramResult::kNodeLevel);
    CHECK(v.size() > 9);
    CHECK(Bytes(v.begin(), v.begin() + 4) == node_cmd({'v'}));
    CHECK_EQ(v[4], flextrack::kProtocolVersion);
    CHECK_EQ(v[5], flextrack::kFirmwareMajor);
    CHECK_EQ(v[6], flextrack::kFirmwareMinor);
    CHECK_EQ(v[7], flextrack::kFirmwarePatch);
    CHECK_EQ(v[8], 31);
    std::string text(v.begin() + 9, v.end());
    CHECK(text == "flextrack-node 0.2.0 test");
    CHECK(drain_uart(core, 0).empty());  // never sent to the sensor
}

void test_identify_blinks_for_n_seconds() {
    NodeCore core(Config(), 0);
    Bytes r = datagram(core, node_cmd({'I', 3}), 1000);
    CHECK(r == node_cmd({'i', 3}));
    CHECK(core.identify_active(1000));
    CHECK(core.led_on(1000, true));
    CHECK(!core.led_on(1100, true));
    CHECK(core.led_on(1200, true));
    CHECK(core.identify_active(3999));
    CHECK(!core.identify_active(4000));
    datagram(core, node_cmd({'I', 10}), 5000);
    CHECK(core.identify_active(5001));
    datagram(core, node_cmd({'I', 0}), 5002);
    CHECK(!core.identify_active(5003));
    // Wrong length.
    r = datagram(core, node_cmd({'I'}), 0);
    CHECK(r == node_cmd({'!', 'I', 2}));
}

void test_led_patterns() {
    NodeCore core(Config(), 0);
    // Wi-Fi connecting: 1 Hz.
    CHECK(core.led_on(0, false));
    CHECK(!core.led_on(500, false));
    CHECK(core.led_on(1000, false));
    // Connected, no frames: a 50 ms flash every 2 s.
    CHECK(core.led_on(2010, true));
    CHECK(!core.led_on(2100, true));
    // Frames flowing: dark.
    feed(core, cycle(kQuatOnly, 0), 4000);
    CHECK(!core.led_on(4010, true));
}

void test_status_reply() {
    NodeCore core(Config(), 0);
    for (int s = 0; s < 3; ++s) feed(core, cycle(kTimeQuat, s), 10);
    query(core, 20);
    query(core, 20);
    datagram(core, Bytes{0xFF, 0xAA, 0x02, 0x0E}, 20);
    Bytes r = datagram(core, node_cmd({'S'}), 30);
    CHECK_EQ(r.size(), 6u + 4u * flextrack::kStatusFieldCount);
    CHECK(Bytes(r.begin(), r.begin() + 4) == node_cmd({'s'}));
    CHECK_EQ(r[4], flextrack::kProtocolVersion);
    CHECK_EQ(r[5], 32);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kFramesAccepted), 6u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kUartBytes), 66u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kQueries), 2u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kRepeatReplies), 1u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kSetsCompleted), 2u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kCmdBytesRefused), 4u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kNodeCommands), 1u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kDatagramsIn), 4u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kStatusUartBaud), 115200u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kStatusFramesInSet), 2u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kStatusSetAgeMs), 20u);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kStatusUptimeMs), 30u);
    // Nothing held: age FFFFFFFF.
    NodeCore empty;
    r = datagram(empty, node_cmd({'S'}), 0);
    CHECK_EQ(u32_at(r, 6 + 4 * flextrack::kStatusSetAgeMs), 0xFFFFFFFFu);
    // 'Z' resets the counters.
    r = datagram(core, node_cmd({'Z'}), 40);
    CHECK(r == node_cmd({'z'}));
    CHECK_EQ(core.counter(flextrack::kFramesAccepted), 0u);
}

void test_node_level_errors_and_foreign_prefixes() {
    NodeCore core;
    CHECK(datagram(core, node_cmd({'Q'})) == node_cmd({'!', 'Q', 1}));
    CHECK(datagram(core, kPrefix) == node_cmd({'!', 0, 2}));
    CHECK(datagram(core, node_cmd({'A', 1, 0, 0, 0})) == node_cmd({'!', 'A', 3}));   // 0 Hz
    CHECK(datagram(core, node_cmd({'A', 1, 0xE9, 0x03, 0})) == node_cmd({'!', 'A', 3}));  // 1001 Hz
    CHECK(datagram(core, node_cmd({'A', 1, 100})) == node_cmd({'!', 'A', 2}));
    CHECK(datagram(core, node_cmd({'B', 0xE8, 0x03, 0x00, 0x00, 0})) == node_cmd({'!', 'B', 3}));  // 1000 baud
    CHECK(datagram(core, node_cmd({'B', 0x80, 0x25, 0x00, 0x00, 2})) == node_cmd({'!', 'B', 3}));  // AUTO 2
    CHECK(datagram(core, node_cmd({'B', 1})) == node_cmd({'!', 'B', 2}));
    CHECK_EQ(core.counter(flextrack::kQueries), 0u);
    // Near misses are queries, answered like any query.
    for (int s = 0; s < 2; ++s) feed(core, cycle(kQuatOnly, s));
    DatagramResult r;
    CHECK_EQ(datagram(core, Bytes{0xFE, 'F', 'X', 'V'}, 0, kTool, &r).size(), 11u);
    CHECK(r.kind == DatagramResult::kQuery);
    CHECK_EQ(datagram(core, Bytes{0xFE, 'F'}, 0, kTool, &r).size(), 11u);
    CHECK_EQ(datagram(core, Bytes{0xFF}, 0, kTool, &r).size(), 11u);
    CHECK_EQ(datagram(core, Bytes{}, 0, kTool, &r).size(), 11u);
    CHECK_EQ(datagram(core, Bytes{0x00, 0xFF, 0xAA, 0x02, 0x0E, 0x02}, 0, kTool, &r).size(), 11u);
    CHECK(drain_uart(core, 0).empty());
    CHECK_EQ(core.counter(flextrack::kQueries), 5u);
}

void test_baud_command() {
    NodeCore core(Config(), 0);
    Bytes r = datagram(core, node_cmd({'B'}), 0);
    CHECK(r == node_cmd({'b', 0x00, 0xC2, 0x01, 0x00, 0}));  // 115200, auto off
    // Behind a queued command: the command goes first, at the old rate.
    datagram(core, Bytes{0xFF, 0xAA, 0x27, 0x04, 0x00}, 0);
    r = datagram(core, node_cmd({'B', 0x80, 0x25, 0x00, 0x00, 1}), 0);  // 9600, auto on
    CHECK(r == node_cmd({'b', 0x80, 0x25, 0x00, 0x00, 1}));
    UartWrite w;
    CHECK(core.poll_uart(0, &w) && w.len == 5 && w.baud_after == 0);
    CHECK(core.poll_uart(0, &w) && w.len == 0 && w.baud_after == 9600);
    CHECK(!core.poll_uart(0, &w));
    CHECK_EQ(core.uart_baud(), 9600u);
    r = datagram(core, node_cmd({'B'}), 0);
    CHECK(r == node_cmd({'b', 0x80, 0x25, 0x00, 0x00, 1}));
}

// ------------------------------------------------------------------------------------------------
// Auto-send.

struct Sent {
    uint32_t at;
    Peer to;
    size_t len;
};

std::vector<Sent> run_clock(NodeCore& core, uint32_t from, uint32_t to, uint32_t step = 1) {
    std::vector<Sent> sent;
    uint8_t out[flextrack::kMaxReply];
    for (uint32_t t = from; t != to; t += step) {
        Peer p;
        size_t n;
        while ((n = core.poll_send(t, out, sizeof out, &p)) > 0) sent.push_back(Sent{t, p, n});
    }
    return sent;
}

void test_auto_send_pacing() {
    Config cfg;
    cfg.auto_send = true;
    cfg.auto_hz = 200;
    cfg.auto_jitter_ms = 0;
    cfg.auto_target = Peer(0x7F000001u, 39000);
    NodeCore core(cfg, 0);
    feed(core, cycle(kTimeQuat, 0), 0);
    feed(core, cycle(kTimeQuat, 1), 0);
    std::vector<Sent> s = run_clock(core, 0, 1000);
    CHECK(s.size() == 200u || s.size() == 199u);
    for (size_t i = 1; i < s.size(); ++i) CHECK_EQ(s[i].at - s[i - 1].at, 5u);
    CHECK_EQ(s[0].to.port, 39000);
    CHECK_EQ(s[0].len, 22u);
    CHECK(s[0].at < 5u);
    // A rate that does not divide 1000: 300 Hz, periods of 3 and 4 ms, 300 per second.
    cfg.auto_hz = 300;
    NodeCore c300(cfg, 0);
    feed(c300, cycle(kQuatOnly, 0), 0);
    feed(c300, cycle(kQuatOnly, 1), 0);
    s = run_clock(c300, 0, 3000);
    CHECK(s.size() >= 899u && s.size() <= 900u);
    for (size_t i = 1; i < s.size(); ++i) CHECK(s[i].at - s[i - 1].at == 3u || s[i].at - s[i - 1].at == 4u);
    // The node keeps answering queries while auto-sending.
    CHECK_EQ(query(c300, 3000).size(), 11u);
    CHECK(c300.auto_send_enabled());
}

void test_auto_send_jitter_is_bounded_and_seeded() {
    Config cfg;
    cfg.auto_send = true;
    cfg.auto_hz = 100;
    cfg.auto_jitter_ms = 3;
    cfg.seed = 42;
    NodeCore a(cfg, 0), b(cfg, 0);
    cfg.seed = 43;
    NodeCore c(cfg, 0);
    NodeCore* all[3] = {&a, &b, &c};
    for (NodeCore* n : all) {
        feed(*n, cycle(kQuatOnly, 0), 0);
        feed(*n, cycle(kQuatOnly, 1), 0);
        query(*n, 0, kService);  // the last sender becomes the target
    }
    std::vector<Sent> sa = run_clock(a, 0, 2000), sb = run_clock(b, 0, 2000), sc = run_clock(c, 0, 2000);
    CHECK(sa.size() >= 199u && sa.size() <= 201u);
    CHECK_EQ(sa.size(), sb.size());
    bool same = true, differs = false, jittered = false;
    for (size_t i = 0; i < sa.size(); ++i) same = same && sa[i].at == sb[i].at;
    for (size_t i = 0; i < sa.size() && i < sc.size(); ++i) differs = differs || sa[i].at != sc[i].at;
    CHECK(same);
    CHECK(differs);
    // Send times are a 10 ms grid plus 0..3 ms each: gaps of 7..13 ms.
    for (size_t i = 1; i < sa.size(); ++i) {
        uint32_t gap = sa[i].at - sa[i - 1].at;
        CHECK(gap >= 7u && gap <= 13u);
        jittered = jittered || gap != 10u;
    }
    CHECK(jittered);
    CHECK_EQ(sa[0].to.port, kService.port);
}

void test_auto_send_command_and_late_loop() {
    NodeCore core(Config(), 0);
    feed(core, cycle(kQuatOnly, 0), 0);
    // Enabled with no set held: periods are skipped, not queued.
    Bytes r = datagram(core, node_cmd({'A', 1, 50, 0, 0, 127, 0, 0, 1, 0x10, 0x27}), 0, kTool);
    CHECK(r == node_cmd({'a', 1, 50, 0, 0, 127, 0, 0, 1, 0x10, 0x27}));
    std::vector<Sent> s = run_clock(core, 0, 100);
    CHECK(s.empty());
    CHECK(core.counter(flextrack::kAutoSkipped) >= 4u);
    feed(core, cycle(kQuatOnly, 1), 100);
    s = run_clock(core, 100, 300);
    CHECK(s.size() >= 9u && s.size() <= 11u);
    CHECK_EQ(s[0].to.port, 10000);
    // A loop that stalls for 200 ms sends once when it wakes, not ten times.
    s = run_clock(core, 500, 501);
    CHECK_EQ(s.size(), 1u);
    s = run_clock(core, 501, 519);
    CHECK(s.size() <= 1u);
    // Off.
    r = datagram(core, node_cmd({'A', 0, 0, 0, 0}), 600, kTool);
    CHECK_EQ(r[4], 0);
    CHECK(run_clock(core, 600, 800).empty());
    // Without a target it goes to the sender of the command.
    datagram(core, node_cmd({'A', 1, 100, 0, 0}), 800, kTool);
    s = run_clock(core, 800, 900);
    CHECK(!s.empty());
    CHECK_EQ(s[0].to.port, kTool.port);
}

void test_autobaud_after_24_days_of_silence() {
    // The last valid frame 2^31 ms (24.9 days) before: hunting goes on at its dwell, it does
    // not switch at every poll.
    Config cfg;
    cfg.autobaud = true;
    cfg.uart_baud = 115200;
    NodeCore core(cfg, 0);
    feed(core, cycle(kQuatOnly, 0), 1000);
    std::vector<uint32_t> bauds;
    uint32_t t = 1000u + 0x80000000u;
    drain_uart(core, t, &bauds);
    CHECK_EQ(bauds.size(), 1u);
    for (uint32_t k = 1; k <= 100; ++k) drain_uart(core, t + k, &bauds);
    CHECK_EQ(bauds.size(), 1u);
    drain_uart(core, t + cfg.autobaud_dwell_ms, &bauds);
    CHECK_EQ(bauds.size(), 2u);
    // Across the 32-bit wrap of the clock too.
    NodeCore wrap(cfg, 0xFFFFF000u);
    feed(wrap, cycle(kQuatOnly, 0), 0xFFFFF000u);
    bauds.clear();
    drain_uart(wrap, 0xFFFFF000u + cfg.autobaud_after_ms - 1, &bauds);
    CHECK(bauds.empty());
    drain_uart(wrap, 0xFFFFF000u + cfg.autobaud_after_ms, &bauds);
    CHECK_EQ(bauds.size(), 1u);
}

void test_auto_send_goes_only_to_whoever_configured_it() {
    NodeCore core(Config(), 0);
    feed(core, cycle(kQuatOnly, 0), 0);
    feed(core, cycle(kQuatOnly, 1), 1);
    // A target on another host: refused, and nothing is sent anywhere.
    Bytes r = datagram(core, node_cmd({'A', 1, 50, 0, 0, 10, 0, 0, 9, 0x10, 0x27}), 2, kTool);
    CHECK(r == node_cmd({'!', 'A', 4}));
    CHECK(run_clock(core, 2, 200).empty());
    // Another port of the sender's own address: taken.
    r = datagram(core, node_cmd({'A', 1, 50, 0, 0, 127, 0, 0, 1, 0x10, 0x27}), 200, kTool);
    CHECK_EQ(r[3], 'a');
    std::vector<Sent> s = run_clock(core, 200, 300);
    CHECK(!s.empty());
    CHECK_EQ(s[0].to.ip, kTool.ip);
    CHECK_EQ(s[0].to.port, 10000);
    // A query from someone else does not take the stream over.
    query(core, 300);
    s = run_clock(core, 300, 400);
    CHECK(!s.empty());
    for (const Sent& x : s) CHECK_EQ(x.to.port, 10000);
}

void test_clock_wraps() {
    Config cfg;
    cfg.auto_send = true;
    cfg.auto_hz = 100;
    cfg.auto_jitter_ms = 0;
    cfg.stale_after_ms = 1000;
    uint32_t t0 = 0xFFFFFF00u;
    NodeCore core(cfg, t0);
    feed(core, cycle(kQuatOnly, 0), t0);
    feed(core, cycle(kQuatOnly, 1), t0);
    query(core, t0);
    std::vector<Sent> s = run_clock(core, t0, t0 + 1000u);
    CHECK(s.size() >= 99u && s.size() <= 100u);
    for (size_t i = 1; i < s.size(); ++i) CHECK_EQ(s[i].at - s[i - 1].at, 10u);
    CHECK_EQ(reply_sample(query(core, t0 + 999u)), 1);
    CHECK(query(core, t0 + 1001u).empty());
}

}  // namespace

// ------------------------------------------------------------------------------------------------
// Ring queries (protocol 2).

struct RingReply {
    bool ok = false;
    unsigned n = 0;
    uint16_t boot = 0;
    uint32_t first = 0, newest = 0, lost = 0, now = 0;
    std::vector<int> samples;  // per cycle: the sample number its frames carry
    std::vector<unsigned> ages;
    size_t size = 0;
};

uint32_t le32(const Bytes& b, size_t at) {
    return static_cast<uint32_t>(b[at]) | (static_cast<uint32_t>(b[at + 1]) << 8) |
           (static_cast<uint32_t>(b[at + 2]) << 16) | (static_cast<uint32_t>(b[at + 3]) << 24);
}

RingReply parse_ring(const Bytes& r) {
    RingReply out;
    out.size = r.size();
    if (r.size() < flextrack::kRingHeader || r[0] != 0xFE || r[1] != 'r' || r[2] != 1) return out;
    out.n = r[3];
    out.boot = static_cast<uint16_t>(r[4] | (r[5] << 8));
    out.first = le32(r, 6);
    out.newest = le32(r, 10);
    out.lost = le32(r, 14);
    out.now = le32(r, 18);
    size_t pos = flextrack::kRingHeader;
    for (unsigned i = 0; i < out.n; ++i) {
        if (pos + 3 > r.size()) return out;
        size_t k = r[pos];
        unsigned age = static_cast<unsigned>(r[pos + 1] | (r[pos + 2] << 8));
        size_t len = 3 + 11 * k;
        if (k == 0 || pos + len > r.size()) return out;
        out.samples.push_back(reply_sample(Bytes(r.begin() + pos + 3, r.begin() + pos + len)));
        out.ages.push_back(age);
        pos += len;
    }
    out.ok = pos == r.size();
    return out;
}

Bytes ring_query(bool have_ack, uint16_t boot, uint32_t ack) {
    Bytes q = {0xFE, 'R', 1, static_cast<uint8_t>(have_ack ? 1 : 0),
               static_cast<uint8_t>(boot), static_cast<uint8_t>(boot >> 8),
               static_cast<uint8_t>(ack), static_cast<uint8_t>(ack >> 8),
               static_cast<uint8_t>(ack >> 16), static_cast<uint8_t>(ack >> 24)};
    return q;
}

RingReply ask(NodeCore& core, bool have_ack, uint32_t ack, uint32_t now = 0) {
    DatagramResult res;
    Bytes r = datagram(core, ring_query(have_ack, core.boot_id(), ack), now, kService, &res);
    RingReply p = parse_ring(r);
    if (res.kind != DatagramResult::kRingQuery) p.ok = false;
    return p;
}

// Feeds samples first..last (inclusive) of `types`, one every 5 ms from t0.
void feed_samples(NodeCore& core, const std::vector<uint8_t>& types, int first, int last,
                  uint32_t t0 = 0) {
    for (int s = first; s <= last; ++s) feed(core, cycle(types, s), t0 + 5u * static_cast<uint32_t>(s - first));
}

void test_ring_returns_every_cycle_not_acknowledged() {
    NodeCore core(Config(), 0);
    // Sample 0 is dropped (it may have begun before the node listened); 1..9 are counters 1..9
    // (the last one completes when its last type arrives, the shape being known by then).
    feed_samples(core, kTimeQuat, 0, 9);
    CHECK_EQ(core.ring_newest(), 9u);
    RingReply r = ask(core, false, 0, 100);
    CHECK(r.ok);
    CHECK_EQ(r.n, 9u);
    CHECK_EQ(r.first, 1u);
    CHECK_EQ(r.newest, 9u);
    CHECK_EQ(r.lost, 0u);
    CHECK_EQ(r.now, 100u);
    CHECK_EQ(r.boot, core.boot_id());
    for (unsigned i = 0; i < r.n; ++i) CHECK_EQ(r.samples[i], static_cast<int>(i + 1));
    // Ages: sample s completed at 5 (s) ms, so its age at 100 ms is 100 - 5 s.
    CHECK_EQ(r.ages[0], 95u);
    CHECK_EQ(r.ages[8], 55u);
    // Acknowledged up to 4: 5..9, and the reply is 22 + 5 x (3 + 22) bytes.
    r = ask(core, true, 4, 100);
    CHECK(r.ok);
    CHECK_EQ(r.n, 5u);
    CHECK_EQ(r.first, 5u);
    CHECK_EQ(r.samples[0], 5);
    CHECK_EQ(r.size, 22u + 5u * 25u);
    // All of it held: an empty reply that still says where the node stands.
    r = ask(core, true, 9, 100);
    CHECK(r.ok);
    CHECK_EQ(r.n, 0u);
    CHECK_EQ(r.first, 10u);
    CHECK_EQ(r.newest, 9u);
    // The one-byte query still gets the latest cycle, exactly as before.
    CHECK_EQ(reply_sample(query(core, 100)), 9);
    CHECK_EQ(core.counter(flextrack::kQueries), 4u);
    CHECK_EQ(core.status_field(flextrack::kStatusRingQueries, 0), 3u);
}

void test_ring_counts_exactly_what_it_overwrote() {
    NodeCore core(Config(), 0);
    feed_samples(core, kTimeQuat, 0, 100);  // counters 1..100; the ring keeps 69..100
    RingReply r = ask(core, true, 10, 600);
    CHECK(r.ok);
    CHECK_EQ(r.lost, 58u);  // 11..68
    CHECK_EQ(r.first, 69u);
    CHECK_EQ(r.n, 32u);
    CHECK_EQ(r.samples[0], 69);
    CHECK_EQ(r.samples[31], 100);
    CHECK_EQ(core.status_field(flextrack::kStatusRingLost, 0), 58u);
    // Just inside: ack 68 loses nothing.
    r = ask(core, true, 68, 600);
    CHECK_EQ(r.lost, 0u);
    CHECK_EQ(r.n, 32u);
}

void test_ring_reply_stays_one_datagram() {
    NodeCore core(Config(), 0);
    std::vector<uint8_t> all;
    for (uint8_t t = 0x50; t <= 0x5A; ++t) all.push_back(t);
    feed_samples(core, all, 0, 40);  // 124 bytes per cycle
    RingReply r = ask(core, false, 0, 300);
    CHECK(r.ok);
    CHECK(r.size <= flextrack::kMaxBatchReply);
    CHECK_EQ(r.n, 9u);  // 22 + 9 x 124 = 1138; a tenth would be 1262
    CHECK_EQ(r.first, 9u);
    CHECK_EQ(r.newest, 40u);
    // Asking again from what it got walks through the rest in order.
    uint32_t held = r.first + r.n - 1;
    int replies = 1;
    while (held < 40 && replies < 10) {
        r = ask(core, true, held, 300);
        CHECK(r.ok && r.first == held + 1 && r.lost == 0);
        CHECK_EQ(r.samples[0], static_cast<int>(held + 1));
        held += r.n;
        ++replies;
    }
    CHECK_EQ(held, 40u);
    CHECK_EQ(replies, 4);
    // A buffer too small for the header gets nothing, never a cut reply.
    uint8_t small[10];
    Bytes q = ring_query(false, 0, 0);
    DatagramResult res = core.handle_datagram(q.data(), q.size(), kService, 0, small, sizeof small);
    CHECK_EQ(res.reply_len, 0u);
}

void test_ring_after_a_reboot_or_with_a_foreign_ack() {
    Config a;
    a.boot_id = 0x1234;
    NodeCore core(a, 0);
    feed_samples(core, kTimeQuat, 0, 20);
    // The service holds cycle 500 of another boot: the node gives all it has, counts no loss.
    DatagramResult res;
    RingReply r = parse_ring(datagram(core, ring_query(true, 0x9999, 500), 200, kService, &res));
    CHECK(r.ok);
    CHECK_EQ(r.boot, 0x1234);
    CHECK_EQ(r.first, 1u);
    CHECK_EQ(r.n, 20u);
    CHECK_EQ(r.lost, 0u);
    // This boot's id but a counter it never had (ahead of the newest): all it has, no loss.
    r = ask(core, true, 5000, 200);
    CHECK(r.ok && r.first == 1 && r.n == 20 && r.lost == 0);
    // A malformed ring query (wrong length, wrong version) is answered without its ACK.
    Bytes q = ring_query(true, 0x1234, 19);
    q.push_back(0);
    r = parse_ring(datagram(core, q, 200, kService, &res));
    CHECK(r.ok && r.first == 1 && r.n == 20);
    q = ring_query(true, 0x1234, 19);
    q[2] = 7;
    r = parse_ring(datagram(core, q, 200, kService, &res));
    CHECK(r.ok && r.first == 1);
    // Boot ids differ between boots drawn from different seeds, and are never 0.
    Config b;
    b.seed = 2;
    Config c;
    c.seed = 3;
    NodeCore nb(b, 0), nc(c, 0);
    CHECK(nb.boot_id() != 0 && nc.boot_id() != 0 && nb.boot_id() != nc.boot_id());
}

void test_ring_before_any_cycle_and_a_cycle_extended() {
    NodeCore core(Config(), 0);
    RingReply r = ask(core, false, 0, 0);
    CHECK(r.ok);
    CHECK_EQ(r.n, 0u);
    CHECK_EQ(r.newest, 0u);
    CHECK_EQ(r.first, 1u);
    // Quaternion-only cycles; then the acceleration type appears: the shape is re-learnt, and no
    // cycle is numbered twice.
    feed_samples(core, kQuatOnly, 0, 5);
    uint32_t before = core.ring_newest();
    feed_samples(core, {0x51, 0x59}, 6, 12, 100);
    r = ask(core, true, before, 200);
    CHECK(r.ok);
    CHECK(r.n >= 1);
    for (unsigned i = 1; i < r.n; ++i) CHECK(r.samples[i] > r.samples[i - 1]);
    CHECK_EQ(r.samples[r.n - 1], 12);
    CHECK_EQ(r.first + r.n - 1, core.ring_newest());
}

int main() {
    run("identity quaternion bytes", test_identity_quaternion_bytes);
    run("auto-baud after 24.9 days of silence", test_autobaud_after_24_days_of_silence);
    run("auto-send goes only to whoever configured it", test_auto_send_goes_only_to_whoever_configured_it);
    run("frames split at every byte boundary", test_split_at_every_byte_boundary);
    run("garbage before and between frames", test_garbage_before_and_between_frames);
    run("false header inside garbage", test_false_header_inside_garbage);
    run("unknown type is counted", test_unknown_type_is_counted);
    run("bad checksum never reaches a reply", test_bad_checksum_never_reaches_a_reply);
    run("query before any complete set", test_query_before_any_complete_set);
    run("quaternion-only stream", test_quaternion_only_stream);
    run("time + quaternion stream", test_time_quaternion_stream);
    run("reply is the sensor's bytes in TYPE order", test_reply_is_the_sensor_bytes_in_type_order);
    run("reply never mixes two cycles (random damage)", test_reply_never_mixes_two_cycles);
    run("lost end and start do not join two cycles", test_lost_end_and_start_do_not_join_two_cycles);
    run("output content changes", test_output_content_changes);
    run("damage before every cycle does not lock the node out", test_damage_before_every_cycle_does_not_lock_out);
    run("overrun and reset drop the cycle", test_overrun_and_reset_drop_the_cycle);
    run("stale sets are not served", test_stale_sets_are_not_served);
    run("repeats and fresh counts", test_repeats_and_fresh_counts);
    run("one command forwarded verbatim", test_one_command_is_forwarded_verbatim);
    run("several commands paced in order", test_several_commands_are_paced_in_order);
    run("ragged tail refused", test_ragged_tail_is_refused);
    run("command queue overflow counted", test_command_queue_overflow_is_counted);
    run("register read reply goes to the reader", test_register_read_reply_goes_to_the_reader);
    run("node follows a BAUD write after unlock", test_node_follows_a_baud_write_after_unlock);
    run("auto-baud hunts when silent", test_autobaud_hunts_when_silent);
    run("node-level V", test_version);
    run("node-level I blinks for N seconds", test_identify_blinks_for_n_seconds);
    run("LED patterns", test_led_patterns);
    run("node-level S and Z", test_status_reply);
    run("node-level errors, near-miss prefixes are queries", test_node_level_errors_and_foreign_prefixes);
    run("node-level B", test_baud_command);
    run("auto-send pacing (fake clock)", test_auto_send_pacing);
    run("auto-send jitter bounded and seeded", test_auto_send_jitter_is_bounded_and_seeded);
    run("auto-send command, skipped periods, late loop", test_auto_send_command_and_late_loop);
    run("clock wrap", test_clock_wraps);
    run("ring: every cycle not acknowledged, in order", test_ring_returns_every_cycle_not_acknowledged);
    run("ring: exactly the overwritten cycles are lost", test_ring_counts_exactly_what_it_overwrote);
    run("ring: a reply stays one datagram", test_ring_reply_stays_one_datagram);
    run("ring: reboot, foreign or malformed ack", test_ring_after_a_reboot_or_with_a_foreign_ack);
    run("ring: before any cycle; a cycle extended", test_ring_before_any_cycle_and_a_cycle_extended);
    std::printf("%d passed, %d failed\n", g_passed, g_failed);
    return g_failed == 0 ? 0 : 1;
}
