// flextrack node core: everything a flextrack node (WitMotion JY901 on the UART of an ESP-12S)
// does, with no Arduino, no sockets, no heap after construction, no exceptions, no RTTI.
// The sketch (flextrack-node.ino) and the host build (firmware/host/host_main.cpp) are thin
// shells around it: they feed it UART bytes and datagrams, and do what it hands back.
//
// Portable C++11 (the ESP8266 Arduino core's xtensa g++ and the host's g++ both build it).
//
// =================================================================================================
// THE DATAGRAM PROTOCOL (UDP, port 9250 by default)
// =================================================================================================
//
// Sensor frames are the JY901's own, forwarded byte for byte (see
// /work/shared/reference/jy901-protocol.md): 11 bytes `55 TYPE D0..D7 SUM`, SUM = low byte of
// the sum of the first ten bytes. Every incoming datagram is one of three kinds, decided by
// its first bytes (the kinds are numbered as in the code):
//
// 1. COMMAND datagram: starts with `FF AA`.
//    One or several JY901 commands, 5 bytes each: `FF AA REG DATAL DATAH`. Every whole 5-byte
//    command from the start of the datagram that itself starts with `FF AA` is written to the
//    sensor's UART, verbatim and in order (paced Config::command_gap_ms apart, as WitMotion's
//    SDK waits between unlock and write; at most kCommandQueue waiting). A ragged tail (fewer than 5 bytes left) or a 5-byte chunk that
//    does not start with `FF AA` ends the datagram: it and everything after it are dropped and
//    counted (kCmdBytesRefused, kCmdDatagramsRagged). A command datagram gets NO reply from the
//    node itself. The sensor answers only register reads (`FF AA 27 ADDR 00`): its `55 5F ...`
//    reply comes back over the UART a few milliseconds later and the node sends it at once, as
//    its own datagram (several if several are waiting: they are concatenated), to the sender of
//    the latest read command (if that read is at most Config::reg_reply_window_ms old;
//    otherwise it is dropped and counted). 0x5F frames are never part of a query reply.
//    The node follows a BAUD write (`FF AA 04 v 00`, v = 1..9) that went out within
//    Config::unlock_window_ms of an unlock (`FF AA 69 88 B5`): right after writing it, the
//    node switches its own UART to the new rate (commands queued behind it go at the new
//    rate).
//
// 2. NODE-LEVEL datagram: starts with the three bytes `FE 46 54` ("\xFE" "F" "T").
//    Handled by the node itself, never sent to the sensor; always answered (to the sender).
//    Cannot collide with a JY901 command (`FF AA`) nor with the service's query (one byte,
//    00). (An emulator, flextrack-sim, treats it as a query and answers with 55 ... frames:
//    that is how a tool tells the two apart.) Request = `FE 46 54 OP ARGS`; the reply starts
//    with `FE 46 54` and the lowercase opcode, multi-byte numbers little-endian:
//
//      request                          reply
//      FE 46 54 49 N          'I'       FE 46 54 69 N            identify: blink the LED fast
//                                                                for N seconds (N = 0 stops)
//      FE 46 54 56            'V'       FE 46 54 76 PROTO MAJ MIN PAT CAPS TEXT...
//                                       PROTO = kProtocolVersion (2), firmware MAJ.MIN.PAT,
//                                       CAPS bits: 1 identify, 2 auto-send, 4 status,
//                                       8 baud control, 16 ring query (protocol 2);
//                                       TEXT = ASCII, no terminator,
//                                       e.g. "flextrack-node 0.1.0 esp8266"
//      FE 46 54 53            'S'       FE 46 54 73 PROTO COUNT then COUNT x u32 LE in the
//                                       order of enum StatusField below (COUNT = 27 in
//                                       protocol 1, 32 in protocol 2; new fields are only
//                                       ever appended)
//      FE 46 54 41 EN RL RH J [A B C D PL PH]   'A' auto-send
//                                       FE 46 54 61 EN RL RH J A B C D PL PH (14 bytes, the
//                                       settings now in force)
//                                       EN 0 = off, 1 = on; rate R = RL | RH << 8 Hz, 1..1000;
//                                       J = largest random delay after each period, ms
//                                       (0..255); target A.B.C.D:P (P = PL | PH << 8); absent
//                                       or 0.0.0.0 = whoever last sent the node a datagram.
//                                       The node keeps answering queries while auto-sending.
//      FE 46 54 42 [B0 B1 B2 B3 AUTO]   'B' UART baud
//                                       FE 46 54 62 B0 B1 B2 B3 AUTO (9 bytes)
//                                       no arguments: report; with arguments: switch the
//                                       node's UART to baud B (one of the JY901's BAUD table:
//                                       4800 ... 921600) and set auto-baud (AUTO 0 = off,
//                                       1 = on: hunt through the rates when no valid frame
//                                       arrives for Config::autobaud_after_ms). It does NOT
//                                       change the sensor's rate (that is `FF AA 04 ..`).
//      FE 46 54 5A            'Z'       FE 46 54 7A              reset the counters
//      anything else / bad arguments    FE 46 54 21 OP CODE      '!' error: OP = the opcode
//                                       (00 if missing), CODE 1 = unknown opcode, 2 = bad
//                                       length, 3 = bad value
//
// 3. RING QUERY (protocol 2): starts with the two bytes `FE 52` ("\xFE" "R"). The node keeps a
//    ring of its last kRingCycles complete sensor cycles (32: 160 ms at 200 Hz), each numbered
//    by the node's cycle counter (1 for the first complete cycle after boot, +1 per cycle; the
//    ring holds counters newest-31 .. newest) and stamped with the node's millisecond clock when
//    its last byte arrived. The service says which cycle it holds; the node returns every later
//    cycle it still has, oldest first, as many as fit in one datagram (kMaxBatchReply bytes).
//    Numbers are little-endian.
//
//      query (10 bytes)   FE 52 VER FLAGS BOOT(u16) ACK(u32)
//                         VER = 1; FLAGS bit 0 = ACK is valid (the service holds cycle ACK of
//                         boot BOOT). Without it, or when BOOT is not this boot's id, the reply
//                         starts at the oldest cycle in the ring (a node that rebooted hands
//                         over all it has, and nothing is counted lost).
//      reply              FE 72 VER N BOOT(u16) FIRST(u32) NEWEST(u32) LOST(u32) NOW(u32)
//                         then N cycles: K AGE(u16) and K frames of 11 bytes
//                         VER = 1; N = cycles in this reply (0..kRingCycles); BOOT = this boot's
//                         id (never 0); FIRST = counter of the first cycle in the reply (then
//                         FIRST+1, ...; NEWEST+1 when N = 0); NEWEST = the newest complete
//                         cycle's counter (0 = none yet); LOST = cycles after ACK that the ring
//                         overwrote before they were asked for (0 without a valid ACK); NOW =
//                         the node's clock, ms; K = frames of the cycle (1..11), in TYPE order
//                         exactly as the sensor sent them; AGE = NOW minus the time the cycle
//                         completed, ms (65535 = that or older). 22 bytes of header, 3 + 11 K
//                         per cycle. When NEWEST > FIRST + N - 1 there is more: ask again.
//    The reply always goes back, even with N = 0 (the service learns the node is ring-capable);
//    Config::stale_after_ms does not apply (every cycle carries its age). An old node (protocol
//    1) answers this datagram as a QUERY (below) with its latest cycle: a service tells the
//    two apart by the first bytes of the answer (55 ... or FE 72).
//
// 4. QUERY: every other datagram (the service sends one byte, 00; an empty datagram is a
//    query too, as in the emulator). The reply is ONE datagram: the frames of the latest
//    complete sensor cycle, 11 bytes each, concatenated in increasing TYPE order, exactly as
//    the sensor sent them (at most 11 frames, 121 bytes). All frames of a reply come from one
//    sensor output period (see "Cycles" below).
//    A node that holds no complete cycle yet (just booted, sensor silent or unplugged, or the
//    latest set older than Config::stale_after_ms when that is not 0) sends NO REPLY at all
//    (no empty datagram), and counts kQueriesUnanswered.
//
// Auto-send (the paper's comparison mode): when on, the node sends the latest set (the same
// bytes as a query reply) every 1/R s, each after a random delay of 0..J ms (inclusive,
// deterministic xorshift32 PRNG seeded from Config::seed), to the target or the last sender.
// Periods are counted from a fixed schedule, so delays do not accumulate; a late loop does not
// cause a burst. When no set is held it skips the period (kAutoSkipped).
//
// Cycles: the JY901 streams one frame of every enabled type per output period, in increasing
// TYPE order. A frame whose type is <= the previous frame's type starts a new cycle. A cycle
// is complete when the frame with the highest type of the good cycles arrives, or when the
// next cycle starts. Lost or rejected bytes (bad checksum, unknown type, skipped bytes, UART
// overrun) mark damage, judged by the next frame: if it continues the cycle (a higher type),
// the cycle may now join the end of one sample and the start of the next, and is dropped
// (kCyclesDropped); if it starts a new cycle, the cycle before counts only if it had already
// reached the last type, and the new one only if it starts with the good cycles' first type
// or a lower one (else its start may be lost). The first cycle after start-up or a UART reset
// is dropped too (it may have begun before we listened). Queries meanwhile get the previous
// complete set. The shape of a cycle (first and last type) is learnt from clean cycles, or
// from 4 (8 to replace a known one) dropped cycles in a row of the same shape, so that a
// changed RSW register or damage before every cycle cannot lock the node out (the price: if
// the first cycles heard all lost the same first frames, sets short of those types are served
// until the first clean cycle; never mixed ones). Not detectable by any decoder of this
// protocol: a loss of exactly whole frames that leaves nothing rejected (UART losses are
// byte-level in practice), and a false frame whose 8-bit SUM matches by chance (about 1 in 256
// damaged frames).
//
// =================================================================================================

#ifndef FLEXTRACK_NODE_CORE_H
#define FLEXTRACK_NODE_CORE_H

#include <stddef.h>
#include <stdint.h>

namespace flextrack {

// Firmware version (reported by 'V').
const uint8_t kFirmwareMajor = 0;
const uint8_t kFirmwareMinor = 2;
const uint8_t kFirmwarePatch = 0;
// Version of the node-level protocol above (2: the ring query).
const uint8_t kProtocolVersion = 2;
// Version of the ring query and reply format.
const uint8_t kRingVersion = 1;

const uint16_t kDefaultPort = 9250;
const size_t kFrameLen = 11;
const size_t kCommandLen = 5;
// Streamed frame types 0x50..0x5A.
const size_t kStreamTypes = 11;
const uint8_t kHeader = 0x55;
const uint8_t kTypeFirst = 0x50;
const uint8_t kTypeLast = 0x5A;
const uint8_t kTypeRegister = 0x5F;
// Largest query reply: one frame of every streamed type.
const size_t kMaxSetBytes = kStreamTypes * kFrameLen;
// Cycles the ring keeps (160 ms at 200 Hz).
const size_t kRingCycles = 32;
// Ring replies stay within one datagram of this many bytes (well inside a 1500-byte MTU).
const size_t kMaxBatchReply = 1200;
const size_t kRingHeader = 22;
const size_t kRingCycleHeader = 3;
const size_t kRingQueryLen = 10;
// Node-level replies need this much room.
const size_t kMaxNodeReply = 160;
// Output buffers handed to the core should hold this many bytes (every reply fits).
const size_t kMaxReply = kMaxBatchReply;
// 0x5F replies held until sent.
const size_t kMaxRegisterReplies = 4;
// Commands queued for the UART.
const size_t kCommandQueue = 64;
// First bytes of a node-level datagram.
const uint8_t kNodePrefix[3] = {0xFE, 'F', 'T'};

// Node-level opcodes and error codes.
enum NodeOp {
    kOpIdentify = 'I',
    kOpVersion = 'V',
    kOpStatus = 'S',
    kOpAutoSend = 'A',
    kOpBaud = 'B',
    kOpResetCounters = 'Z',
    kOpError = '!'
};
// kErrNotPermitted: an auto-send target on another host than the command's sender.
enum NodeError { kErrUnknownOp = 1, kErrBadLength = 2, kErrBadValue = 3, kErrNotPermitted = 4 };
enum Capability { kCapIdentify = 1, kCapAutoSend = 2, kCapStatus = 4, kCapBaud = 8, kCapRing = 16 };
// First bytes of a ring query and of its reply.
const uint8_t kRingQuery[2] = {0xFE, 'R'};
const uint8_t kRingReply[2] = {0xFE, 'r'};

// Counters (they only grow, until 'Z').
enum Counter {
    kUartBytes,           // bytes fed from the UART
    kFramesAccepted,      // valid frames (any type, 0x5F included)
    kBadChecksums,        // header + known type whose SUM did not match
    kUnknownTypes,        // 0x55 followed by a type the protocol does not define
    kSkippedBytes,        // bytes thrown away while resynchronising
    kUartOverruns,        // UART receive overruns reported by the platform
    kSetsCompleted,       // complete cycles that became the latest set
    kCyclesDropped,       // cycles dropped (damaged, or first after a reset)
    kDatagramsIn,         // every datagram received
    kQueries,             // query datagrams
    kQueriesUnanswered,   // queries while no (fresh enough) set was held: no reply sent
    kRepeatReplies,       // query replies carrying the same set as the previous reply
    kCommandsForwarded,   // 5-byte commands queued for the UART
    kCmdDatagramsRagged,  // command datagrams with a ragged or foreign tail
    kCmdBytesRefused,     // bytes of those tails, and of commands refused on a full queue
    kUartBytesOut,        // bytes handed to the UART
    kRegisterReplies,     // 0x5F frames sent to the host that read
    kRegisterDropped,     // 0x5F frames nobody asked for (recently), or the queue was full
    kNodeCommands,        // node-level datagrams handled (errors included)
    kAutoSent,            // auto-send datagrams
    kAutoSkipped,         // auto-send periods with no set to send
    kBaudChanges,         // switches of the node's own UART rate (follow, 'B', auto-baud)
    kCounterCount
};

// Fields of the 'S' reply, in order: the counters above, then these gauges.
enum StatusField {
    kStatusUartBaud = kCounterCount,  // the node's UART rate now
    kStatusFramesInSet,               // frames in the latest set (0 = none)
    kStatusSetAgeMs,                  // ms since the latest set completed; FFFFFFFF = none
    kStatusFreshSinceQuery,           // sets completed since the latest query
    kStatusUptimeMs,                  // ms since the core started
    // Protocol 2.
    kStatusRingNewest,                // counter of the newest cycle in the ring (0 = none)
    kStatusRingQueries,               // ring queries answered
    kStatusRingCyclesSent,            // cycles sent in ring replies (repeats included)
    kStatusRingLost,                  // cycles reported lost (overwritten before asked for)
    kStatusBootId,                    // this boot's id
    kStatusFieldCount
};

// An IPv4 address and port: ip = (a << 24) | (b << 16) | (c << 8) | d for a.b.c.d.
struct Peer {
    uint32_t ip;
    uint16_t port;
    Peer() : ip(0), port(0) {}
    Peer(uint32_t ip_, uint16_t port_) : ip(ip_), port(port_) {}
    bool valid() const { return ip != 0 && port != 0; }
};

struct Config {
    uint32_t uart_baud;            // rate the UART starts at (115200)
    bool autobaud;                 // hunt for the sensor's rate when no frames arrive (false)
    uint32_t autobaud_after_ms;    // silence before the first switch (3000)
    uint32_t autobaud_dwell_ms;    // time at each rate while hunting (1500)
    bool follow_baud;              // switch with a forwarded BAUD write after an unlock (true)
    uint32_t unlock_window_ms;     // how long an unlock counts (10000, as the emulator)
    uint32_t command_gap_ms;       // spacing of forwarded commands on the UART (2; 0 = none)
    uint32_t stale_after_ms;       // a set older than this is not served; 0 = never (0)
    uint32_t reg_reply_window_ms;  // a 0x5F goes to a reader at most this old (2000)
    uint32_t no_frames_led_ms;     // LED heartbeat when no frame for this long (2000)
    bool auto_send;                // auto-send at start (false)
    uint16_t auto_hz;              // (100)
    uint8_t auto_jitter_ms;        // (2, as the emulator's default)
    Peer auto_target;              // invalid = last sender
    uint32_t seed;                 // PRNG seed (1)
    uint16_t boot_id;              // this boot's id in ring replies; 0 = drawn from the seed (0)
    const char* platform;          // word in the 'V' text ("host")
    Config();
};

// Bytes for the UART: write data[0..len), then, if baud_after != 0, wait until they are out
// and switch the UART to baud_after (len may be 0: a switch only).
struct UartWrite {
    const uint8_t* data;
    size_t len;
    uint32_t baud_after;
};

// What handle_datagram did.
struct DatagramResult {
    enum Kind { kQuery, kCommands, kNodeLevel, kRingQuery };
    Kind kind;
    size_t reply_len;       // bytes written to `out` to send back to the sender; 0 = none
    size_t commands_queued; // commands queued for the UART (they leave through poll_uart)
};

class NodeCore {
  public:
    explicit NodeCore(const Config& cfg = Config(), uint32_t now_ms = 0);

    // Bytes received from the sensor.
    void feed_uart(const uint8_t* data, size_t n, uint32_t now_ms);
    // The platform lost received bytes (receive FIFO overrun): the cycle in progress is damaged.
    void uart_overrun(uint32_t now_ms);
    // The byte stream was interrupted (port reopened): forget the partial frame and cycle.
    void uart_reset(uint32_t now_ms);

    // One datagram from `from`. Writes the reply (if any) to out[0..cap) and returns its length.
    DatagramResult handle_datagram(const uint8_t* in, size_t n, const Peer& from,
                                   uint32_t now_ms, uint8_t* out, size_t cap);

    // Next write for the UART, if one is due now. Call until it returns false.
    bool poll_uart(uint32_t now_ms, UartWrite* w);

    // Next unsolicited datagram (0x5F register replies, auto-send), if one is due now: writes
    // it to out and its destination to *to, returns its length (0 = nothing). Call until 0.
    size_t poll_send(uint32_t now_ms, uint8_t* out, size_t cap, Peer* to);

    // Longest a caller may sleep before poll_uart / poll_send have something (capped at 1000).
    uint32_t ms_until_due(uint32_t now_ms) const;

    // Whether the status LED should be lit: identify (fast blink, 5 Hz), Wi-Fi not connected
    // (slow blink, 1 Hz), no sensor frames (50 ms flash every 2 s), otherwise off.
    bool led_on(uint32_t now_ms, bool wifi_connected) const;

    uint32_t counter(Counter c) const { return counters_[c]; }
    uint32_t status_field(StatusField f, uint32_t now_ms) const;
    uint32_t uart_baud() const { return baud_; }
    bool auto_send_enabled() const { return auto_on_; }
    bool identify_active(uint32_t now_ms) const;
    // The latest set (what a query would get), 0 if none. Does not count as a query.
    size_t latest_set(uint8_t* out, size_t cap) const;
    // Types in the latest set: bit n = type 0x50 + n (the RSW layout).
    uint16_t latest_types() const { return latest_mask_; }
    // Counter of the newest cycle in the ring (0 = none yet), and this boot's id.
    uint32_t ring_newest() const { return ring_newest_; }
    uint16_t boot_id() const { return boot_id_; }

    // Helpers shared with the tests.
    static uint8_t checksum(const uint8_t* p, size_t n);
    static bool known_type(uint8_t t) { return (t >= kTypeFirst && t <= kTypeLast) || t == kTypeRegister; }
    // JY901 BAUD register value (1..9) to bits per second, 0 if none.
    static uint32_t baud_from_code(uint8_t code);
    static uint8_t code_from_baud(uint32_t baud);

  private:
    struct QueuedCommand {
        uint8_t bytes[kCommandLen];
        uint32_t baud_switch;  // not 0: a switch of the node's own UART, no bytes
    };

    void push_byte(uint8_t b, uint32_t now_ms);
    void discard_front(size_t k);
    void on_frame(uint32_t now_ms);
    void on_stream_frame(uint8_t idx, uint32_t now_ms);
    void damage();
    void close_cycle(bool tail_ok, uint32_t now_ms);
    bool cur_complete() const;
    void start_cycle(bool head_ok);
    void publish(uint32_t now_ms);
    bool set_servable(uint32_t now_ms) const;
    size_t node_level(const uint8_t* in, size_t n, const Peer& from, uint32_t now_ms,
                      uint8_t* out, size_t cap);
    size_t status_reply(uint32_t now_ms, uint8_t* out, size_t cap) const;
    size_t auto_reply(uint8_t* out, size_t cap) const;
    size_t baud_reply(uint8_t* out, size_t cap) const;
    size_t ring_reply(const uint8_t* in, size_t n, uint32_t now_ms, uint8_t* out, size_t cap);
    void ring_push(uint32_t now_ms, bool replace);
    void enable_auto(bool on, uint16_t hz, uint8_t jitter, const Peer& target, uint32_t now_ms);
    void schedule_next_auto(bool first);
    bool queue_push(const uint8_t* bytes, uint32_t baud_switch);
    void switch_baud(uint32_t baud, uint32_t now_ms);
    uint32_t next_random();
    void count(Counter c, uint32_t k = 1) { counters_[c] += k; }

    Config cfg_;
    uint32_t start_ms_;
    uint32_t counters_[kCounterCount];

    // Frame assembly.
    uint8_t buf_[kFrameLen];
    size_t len_;

    // Cycle in progress.
    uint8_t cur_[kStreamTypes][kFrameLen];
    uint16_t cur_mask_;
    int cur_first_;
    int cur_last_;
    bool cur_open_;
    bool cur_head_ok_;    // nothing of its start can be missing
    bool cur_damaged_;    // may join two samples: never served, teaches nothing
    bool cur_published_;
    bool pending_damage_;
    int good_first_;  // first and last type of the latest good cycle, -1 = unknown
    int good_last_;
    int cand_first_;  // shape of the latest cycles of unknown head or tail, and how many in a row
    int cand_last_;
    int cand_votes_;

    // Latest complete set.
    uint8_t latest_[kMaxSetBytes];
    size_t latest_len_;
    uint16_t latest_mask_;
    uint32_t latest_ms_;
    uint32_t set_seq_;
    uint32_t replied_seq_;
    bool replied_any_;
    uint32_t fresh_since_query_;

    // The ring of recent complete cycles: the cycle with counter c is at ring_[c % kRingCycles].
    struct RingEntry {
        uint32_t counter;
        uint32_t done_ms;
        uint8_t frames;
        uint8_t bytes[kMaxSetBytes];
    };
    RingEntry ring_[kRingCycles];
    uint32_t ring_newest_;
    uint16_t boot_id_;
    uint32_t ring_queries_;
    uint32_t ring_sent_;
    uint32_t ring_lost_;

    // Sensor frames seen (for auto-baud and the LED).
    bool any_frame_;
    // A valid frame came since the last baud switch (auto-baud counts silence from it).
    bool frame_since_baud_;
    uint32_t last_frame_ms_;

    // 0x5F replies.
    uint8_t reg_[kMaxRegisterReplies][kFrameLen];
    size_t reg_count_;
    Peer reg_peer_;
    uint32_t reg_peer_ms_;
    bool reg_peer_set_;

    // UART output.
    QueuedCommand queue_[kCommandQueue];
    size_t q_head_;
    size_t q_len_;
    uint8_t uart_out_[kCommandLen];
    uint32_t last_cmd_ms_;
    bool cmd_sent_any_;
    uint32_t unlock_ms_;
    bool unlocked_any_;
    uint32_t baud_;
    bool autobaud_;
    bool hunting_;
    uint32_t baud_since_ms_;

    // Auto-send.
    bool auto_on_;
    uint16_t auto_hz_;
    uint8_t auto_jitter_;
    Peer auto_target_;
    uint32_t auto_slot_ms_;
    uint32_t auto_frac_;
    uint32_t auto_send_at_ms_;
    uint32_t rng_;

    Peer last_sender_;

    // Identify.
    bool identify_;
    uint32_t identify_start_ms_;
    uint32_t identify_until_ms_;
};

}  // namespace flextrack

#endif  // FLEXTRACK_NODE_CORE_H
