// flextrack-node-host: the node firmware's core (../flextrack-node/node_core.*) on a PC, with
// POSIX sockets and poll(). It reads the sensor's serial bytes from a FIFO, a pty or tty, a
// regular file or stdin, and answers UDP exactly as the ESP-12S does. Loopback only.
//
//   flextrack-node-host --uart PATH --listen 127.0.1.K:9250 [--uart-out PATH]
//                       [--auto-send HZ [--target ADDR:PORT] [--jitter-ms MS]] [--quiet] ...
//
// See --help, and firmware/README.md for the datagram protocol.

#include "node_core.h"

#include <arpa/inet.h>
#include <cerrno>
#include <csignal>
#include <cstdarg>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <string>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

namespace {

const char* const kProg = "flextrack-node-host";

volatile sig_atomic_t g_stop = 0;

void on_signal(int) { g_stop = 1; }

[[noreturn]] void fail(const char* fmt, ...) {
    std::fprintf(stderr, "%s: ", kProg);
    va_list ap;
    va_start(ap, fmt);
    std::vfprintf(stderr, fmt, ap);
    va_end(ap);
    std::fprintf(stderr, "\n");
    std::exit(1);
}

void usage(FILE* to) {
    std::fprintf(to,
        "usage: %s --uart PATH --listen ADDR:PORT [options]\n"
        "\n"
        "Runs the flextrack node firmware core on this machine: reads JY901 serial bytes from\n"
        "PATH and answers UDP on ADDR:PORT as a JY901 + ESP-12S node does. Loopback only.\n"
        "\n"
        "  --uart PATH          sensor bytes: a FIFO (reopened when its writer goes away; the\n"
        "                       last frames are served meanwhile), a pty or tty (set raw),\n"
        "                       a regular file (read once), or - for stdin\n"
        "  --listen ADDR:PORT   UDP address to serve, inside 127.0.0.0/8 (e.g. 127.0.1.200:9250)\n"
        "  --uart-out PATH      where forwarded FF AA commands go (a FIFO, a file, or the same\n"
        "                       tty as --uart); without it they are counted and dropped\n"
        "  --auto-send HZ       also send the latest set at HZ (1..1000) without queries\n"
        "  --target ADDR:PORT   auto-send destination (127.0.0.0/8); default: the last sender\n"
        "  --jitter-ms MS       largest random delay after each auto-send period (default 2)\n"
        "  --seed N             seed of the auto-send PRNG (default: from the clock)\n"
        "  --stale-after-ms MS  do not serve a set older than MS (default 0: serve forever)\n"
        "  --command-gap-ms MS  spacing of forwarded commands (default 2)\n"
        "  --baud B             UART rate for a tty --uart (default 115200)\n"
        "  --autobaud           hunt for the sensor's rate on a tty when no frames arrive\n"
        "  --status-every S     seconds between status lines on stderr (default 5)\n"
        "  --drop-percent P     testing: lose P%% (0..90) of the datagrams received and of those\n"
        "                       sent, as a radio would (a fixed PRNG sequence)\n"
        "  --quiet              no status lines\n"
        "  --help               this text\n"
        "\n"
        "Exits 0 on SIGINT or SIGTERM, 1 on bad arguments.\n",
        kProg);
}

uint32_t now_ms() {
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return static_cast<uint32_t>(static_cast<uint64_t>(ts.tv_sec) * 1000u +
                                 static_cast<uint64_t>(ts.tv_nsec) / 1000000u);
}

bool parse_uint(const std::string& s, unsigned long lo, unsigned long hi, unsigned long* out) {
    if (s.empty() || s[0] == '-' || s[0] == '+') return false;
    errno = 0;
    char* end = nullptr;
    unsigned long v = std::strtoul(s.c_str(), &end, 10);
    if (errno || !end || *end || v < lo || v > hi) return false;
    *out = v;
    return true;
}

// "A.B.C.D:PORT" inside 127.0.0.0/8, or exit 1 naming the flag.
flextrack::Peer parse_loopback(const char* flag, const std::string& s) {
    size_t colon = s.rfind(':');
    if (colon == std::string::npos) fail("%s %s: expected ADDR:PORT, e.g. 127.0.1.200:9250", flag, s.c_str());
    std::string host = s.substr(0, colon);
    unsigned long port = 0;
    if (!parse_uint(s.substr(colon + 1), 1, 65535, &port))
        fail("%s %s: the port must be 1..65535", flag, s.c_str());
    in_addr a;
    if (inet_pton(AF_INET, host.c_str(), &a) != 1)
        fail("%s %s: not an IPv4 address (ADDR:PORT, e.g. 127.0.1.200:9250)", flag, s.c_str());
    uint32_t ip = ntohl(a.s_addr);
    if ((ip >> 24) != 127)
        fail("%s %s: refused, only loopback addresses (127.0.0.0/8) are allowed", flag, s.c_str());
    return flextrack::Peer(ip, static_cast<uint16_t>(port));
}

sockaddr_in to_sockaddr(const flextrack::Peer& p) {
    sockaddr_in sa;
    std::memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_addr.s_addr = htonl(p.ip);
    sa.sin_port = htons(p.port);
    return sa;
}

std::string peer_text(const flextrack::Peer& p) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%u.%u.%u.%u:%u", p.ip >> 24, (p.ip >> 16) & 0xFF,
                  (p.ip >> 8) & 0xFF, p.ip & 0xFF, p.port);
    return buf;
}

speed_t speed_for(uint32_t baud) {
    switch (baud) {
        case 4800: return B4800;
        case 9600: return B9600;
        case 19200: return B19200;
        case 38400: return B38400;
        case 57600: return B57600;
        case 115200: return B115200;
        case 230400: return B230400;
        case 460800: return B460800;
        case 921600: return B921600;
        default: return B115200;
    }
}

void set_tty(int fd, uint32_t baud) {
    termios t;
    if (tcgetattr(fd, &t) != 0) return;
    cfmakeraw(&t);
    t.c_cflag |= CLOCAL | CREAD;
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 0;
    cfsetispeed(&t, speed_for(baud));
    cfsetospeed(&t, speed_for(baud));
    tcsetattr(fd, TCSANOW, &t);
}

enum class Kind { None, Fifo, Tty, File, Stdin };

const char* kind_name(Kind k) {
    switch (k) {
        case Kind::Fifo: return "fifo";
        case Kind::Tty: return "tty";
        case Kind::File: return "file";
        case Kind::Stdin: return "stdin";
        default: return "none";
    }
}

struct Options {
    std::string uart;
    std::string uart_out;
    flextrack::Peer listen;
    bool have_listen = false;
    unsigned long auto_hz = 0;
    flextrack::Peer target;
    unsigned long jitter_ms = 2;
    bool have_seed = false;
    unsigned long seed = 0;
    unsigned long stale_ms = 0;
    unsigned long gap_ms = 2;
    unsigned long baud = 115200;
    bool autobaud = false;
    unsigned long status_every = 5;
    unsigned long drop_percent = 0;
    bool quiet = false;
};

Options parse_args(int argc, char** argv) {
    Options o;
    bool have_target = false;
    for (int i = 1; i < argc; ++i) {
        std::string arg = argv[i];
        std::string value;
        bool inline_value = false;
        if (arg.rfind("--", 0) == 0) {
            size_t eq = arg.find('=');
            if (eq != std::string::npos) {
                value = arg.substr(eq + 1);
                arg = arg.substr(0, eq);
                inline_value = true;
            }
        }
        auto need = [&](const char* flag) -> std::string {
            if (inline_value) return value;
            if (i + 1 >= argc) fail("%s needs a value (see --help)", flag);
            return argv[++i];
        };
        auto flag_only = [&](const char* flag) {
            if (inline_value) fail("%s takes no value", flag);
        };
        if (arg == "--help" || arg == "-h") {
            usage(stdout);
            std::exit(0);
        } else if (arg == "--uart") {
            o.uart = need("--uart");
            if (o.uart.empty()) fail("--uart needs a path (or - for stdin)");
        } else if (arg == "--uart-out") {
            o.uart_out = need("--uart-out");
            if (o.uart_out.empty()) fail("--uart-out needs a path");
        } else if (arg == "--listen") {
            o.listen = parse_loopback("--listen", need("--listen"));
            o.have_listen = true;
        } else if (arg == "--target") {
            o.target = parse_loopback("--target", need("--target"));
            have_target = true;
        } else if (arg == "--auto-send") {
            std::string v = need("--auto-send");
            if (!parse_uint(v, 1, 1000, &o.auto_hz)) fail("--auto-send %s: the rate must be 1..1000 Hz", v.c_str());
        } else if (arg == "--jitter-ms") {
            std::string v = need("--jitter-ms");
            if (!parse_uint(v, 0, 255, &o.jitter_ms)) fail("--jitter-ms %s: must be 0..255", v.c_str());
        } else if (arg == "--seed") {
            std::string v = need("--seed");
            if (!parse_uint(v, 0, 0xFFFFFFFFul, &o.seed)) fail("--seed %s: must be 0..4294967295", v.c_str());
            o.have_seed = true;
        } else if (arg == "--stale-after-ms") {
            std::string v = need("--stale-after-ms");
            if (!parse_uint(v, 0, 86400000ul, &o.stale_ms)) fail("--stale-after-ms %s: must be 0..86400000", v.c_str());
        } else if (arg == "--command-gap-ms") {
            std::string v = need("--command-gap-ms");
            if (!parse_uint(v, 0, 1000, &o.gap_ms)) fail("--command-gap-ms %s: must be 0..1000", v.c_str());
        } else if (arg == "--baud") {
            std::string v = need("--baud");
            if (!parse_uint(v, 1, 921600, &o.baud) || !flextrack::NodeCore::code_from_baud(static_cast<uint32_t>(o.baud)))
                fail("--baud %s: one of 4800 9600 19200 38400 57600 115200 230400 460800 921600", v.c_str());
        } else if (arg == "--autobaud") {
            flag_only("--autobaud");
            o.autobaud = true;
        } else if (arg == "--status-every") {
            std::string v = need("--status-every");
            if (!parse_uint(v, 1, 3600, &o.status_every)) fail("--status-every %s: must be 1..3600 s", v.c_str());
        } else if (arg == "--drop-percent") {
            std::string v = need("--drop-percent");
            if (!parse_uint(v, 0, 90, &o.drop_percent)) fail("--drop-percent %s: must be 0..90", v.c_str());
        } else if (arg == "--quiet" || arg == "-q") {
            flag_only("--quiet");
            o.quiet = true;
        } else {
            fail("unknown argument %s (see --help)", argv[i]);
        }
    }
    if (o.uart.empty()) fail("--uart PATH is required (see --help)");
    if (!o.have_listen) fail("--listen ADDR:PORT is required, e.g. --listen 127.0.1.200:9250");
    if (have_target && !o.auto_hz) fail("--target needs --auto-send HZ");
    if (o.uart_out == "-") fail("--uart-out -: stdout is not supported, give a path");
    return o;
}

// The sensor side: where bytes come from and where commands go.
class Uart {
  public:
    Uart(const Options& o, bool quiet) : path_(o.uart), out_path_(o.uart_out), baud_(static_cast<uint32_t>(o.baud)), quiet_(quiet) {}

    void start() {
        if (path_ == "-") {
            kind_ = Kind::Stdin;
            fd_ = STDIN_FILENO;
            int fl = fcntl(fd_, F_GETFL);
            if (fl >= 0) fcntl(fd_, F_SETFL, fl | O_NONBLOCK);
        } else {
            struct stat st;
            if (stat(path_.c_str(), &st) != 0) fail("--uart %s: %s", path_.c_str(), std::strerror(errno));
            if (S_ISFIFO(st.st_mode)) kind_ = Kind::Fifo;
            else if (S_ISCHR(st.st_mode)) kind_ = Kind::Tty;
            else if (S_ISREG(st.st_mode)) kind_ = Kind::File;
            else fail("--uart %s: not a FIFO, tty, regular file or -", path_.c_str());
            if (!open_in()) fail("--uart %s: %s", path_.c_str(), std::strerror(errno));
        }
        if (!out_path_.empty()) {
            struct stat st;
            if (stat(out_path_.c_str(), &st) == 0) {
                if (S_ISFIFO(st.st_mode)) out_kind_ = Kind::Fifo;
                else if (S_ISCHR(st.st_mode)) out_kind_ = Kind::Tty;
                else out_kind_ = Kind::File;
            } else {
                out_kind_ = Kind::File;  // created on first use
            }
            open_out();
        }
    }

    int fd() const { return fd_; }
    Kind kind() const { return kind_; }
    bool open() const { return fd_ >= 0; }

    // Reads what is there into the core. Returns false at EOF of a file or stdin (then closed).
    void read_into(flextrack::NodeCore& core) {
        uint8_t buf[4096];
        for (int round = 0; round < 16 && fd_ >= 0; ++round) {
            ssize_t n = ::read(fd_, buf, sizeof buf);
            if (n > 0) {
                core.feed_uart(buf, static_cast<size_t>(n), now_ms());
                continue;
            }
            if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) return;
            // EOF, or EIO from a pty whose other side closed.
            if (kind_ == Kind::Fifo || kind_ == Kind::Tty) {
                close_in();
                core.uart_reset(now_ms());
                if (!open_in()) retry_at_ = now_ms() + 200;
                if (!quiet_) std::fprintf(stderr, "%s: %s: writer went away, waiting for the next one (serving the last frames)\n", kProg, path_.c_str());
            } else {
                if (!quiet_) std::fprintf(stderr, "%s: %s: end of input (serving the last frames)\n", kProg, path_.c_str());
                close_in();
                done_ = true;
            }
            return;
        }
    }

    // Reopens a FIFO or tty that could not be opened; returns the ms to wait before the next try.
    uint32_t maintain(uint32_t now) {
        if (fd_ >= 0 || done_ || kind_ == Kind::Stdin || kind_ == Kind::File) return 1000;
        int32_t left = static_cast<int32_t>(retry_at_ - now);
        if (left > 0) return static_cast<uint32_t>(left);
        if (!open_in()) retry_at_ = now + 200;
        return 200;
    }

    void write(const uint8_t* data, size_t len) {
        if (!len) return;
        if (out_path_.empty()) {
            dropped_ += len;
            return;
        }
        if (out_fd_ < 0) open_out();
        if (out_fd_ < 0) {
            dropped_ += len;
            return;
        }
        ssize_t n = ::write(out_fd_, data, len);
        if (n == static_cast<ssize_t>(len)) return;
        if (n < 0 && (errno == EPIPE || errno == EBADF)) {
            if (out_fd_ != fd_) ::close(out_fd_);
            out_fd_ = -1;
        }
        dropped_ += n > 0 ? len - static_cast<size_t>(n) : len;
    }

    void set_baud(uint32_t baud) {
        baud_ = baud;
        if (out_fd_ >= 0 && out_kind_ == Kind::Tty) tcdrain(out_fd_);
        if (fd_ >= 0 && kind_ == Kind::Tty) set_tty(fd_, baud);
        if (out_fd_ >= 0 && out_fd_ != fd_ && out_kind_ == Kind::Tty) set_tty(out_fd_, baud);
        if (!quiet_) std::fprintf(stderr, "%s: UART now at %u baud%s\n", kProg, baud, kind_ == Kind::Tty ? "" : " (no effect on a FIFO or file)");
    }

    uint64_t dropped() const { return dropped_; }

  private:
    bool open_in() {
        int flags = O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY;
        bool shared = kind_ == Kind::Tty && out_path_ == path_;
        if (shared) flags = (flags & ~O_RDONLY) | O_RDWR;
        fd_ = ::open(path_.c_str(), flags);
        if (fd_ < 0) return false;
        if (kind_ == Kind::Tty) set_tty(fd_, baud_);
        if (shared) out_fd_ = fd_;
        return true;
    }

    void close_in() {
        if (fd_ < 0) return;
        if (out_fd_ == fd_) out_fd_ = -1;
        if (fd_ != STDIN_FILENO) ::close(fd_);
        fd_ = -1;
    }

    void open_out() {
        if (out_kind_ == Kind::Tty && out_path_ == path_) {
            out_fd_ = fd_;  // shared with the input (may be -1 until it reopens)
            return;
        }
        int flags = O_WRONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY;
        if (out_kind_ == Kind::File) flags |= O_CREAT | O_APPEND;
        out_fd_ = ::open(out_path_.c_str(), flags, 0644);  // a FIFO without reader: ENXIO, retried
        if (out_fd_ >= 0 && out_kind_ == Kind::Tty) set_tty(out_fd_, baud_);
    }

    std::string path_;
    std::string out_path_;
    uint32_t baud_;
    bool quiet_;
    Kind kind_ = Kind::None;
    Kind out_kind_ = Kind::None;
    int fd_ = -1;
    int out_fd_ = -1;
    bool done_ = false;
    uint32_t retry_at_ = 0;
    uint64_t dropped_ = 0;
};

}  // namespace

int main(int argc, char** argv) {
    Options o = parse_args(argc, argv);

    struct sigaction sa;
    std::memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
    std::signal(SIGPIPE, SIG_IGN);

    flextrack::Config cfg;
    cfg.platform = "host";
    cfg.uart_baud = static_cast<uint32_t>(o.baud);
    cfg.command_gap_ms = static_cast<uint32_t>(o.gap_ms);
    cfg.stale_after_ms = static_cast<uint32_t>(o.stale_ms);
    cfg.auto_jitter_ms = static_cast<uint8_t>(o.jitter_ms);
    cfg.seed = o.have_seed ? static_cast<uint32_t>(o.seed)
                           : static_cast<uint32_t>(now_ms() ^ (static_cast<uint32_t>(getpid()) << 16));
    // A new boot id at every start, whatever --seed says (the service tells a restart by it).
    cfg.boot_id = static_cast<uint16_t>(now_ms() ^ (static_cast<uint32_t>(getpid()) * 2654435761u));
    if (o.auto_hz) {
        cfg.auto_send = true;
        cfg.auto_hz = static_cast<uint16_t>(o.auto_hz);
        cfg.auto_target = o.target;
    }

    Uart uart(o, o.quiet);
    uart.start();
    cfg.autobaud = o.autobaud && uart.kind() == Kind::Tty;

    int sock = socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (sock < 0) fail("socket: %s", std::strerror(errno));
    sockaddr_in la = to_sockaddr(o.listen);
    if (bind(sock, reinterpret_cast<sockaddr*>(&la), sizeof la) != 0)
        fail("--listen %s: %s", peer_text(o.listen).c_str(), std::strerror(errno));

    flextrack::NodeCore core(cfg, now_ms());
    if (!o.quiet)
        std::fprintf(stderr, "%s: serving %s, sensor bytes from %s (%s)%s%s\n", kProg,
                     peer_text(o.listen).c_str(), o.uart.c_str(), kind_name(uart.kind()),
                     o.uart_out.empty() ? ", commands dropped (no --uart-out)" : "",
                     o.auto_hz ? ", auto-send on" : "");

    uint8_t in[2048];
    uint8_t out[flextrack::kMaxReply];
    uint32_t status_ms = static_cast<uint32_t>(o.status_every * 1000);
    uint32_t next_status = now_ms() + status_ms;
    uint32_t last_frames = 0;
    uint64_t refused_sends = 0;
    uint64_t dropped_datagrams = 0;
    // --drop-percent: a radio's losses, from a fixed xorshift sequence.
    uint32_t drop_rng = 0x2545F491u;
    auto lose = [&]() {
        if (o.drop_percent == 0) return false;
        drop_rng ^= drop_rng << 13;
        drop_rng ^= drop_rng >> 17;
        drop_rng ^= drop_rng << 5;
        bool lost = drop_rng % 100 < o.drop_percent;
        if (lost) ++dropped_datagrams;
        return lost;
    };

    auto send_to = [&](const uint8_t* data, size_t len, const flextrack::Peer& to) {
        if ((to.ip >> 24) != 127) {  // a node-level 'A' may name any target: loopback only here
            ++refused_sends;
            return;
        }
        if (lose()) return;
        sockaddr_in da = to_sockaddr(to);
        sendto(sock, data, len, 0, reinterpret_cast<sockaddr*>(&da), sizeof da);
    };

    while (!g_stop) {
        uint32_t now = now_ms();
        flextrack::UartWrite w;
        while (core.poll_uart(now, &w)) {
            uart.write(w.data, w.len);
            if (w.baud_after) uart.set_baud(w.baud_after);
        }
        flextrack::Peer to;
        size_t n;
        while ((n = core.poll_send(now, out, sizeof out, &to)) > 0) send_to(out, n, to);

        if (!o.quiet && static_cast<int32_t>(now - next_status) >= 0) {
            uint32_t frames = core.counter(flextrack::kFramesAccepted);
            // A counter reset ('Z') starts the count again: the frames since then, never a wrap.
            uint32_t since = frames >= last_frames ? frames - last_frames : frames;
            double rate = since / static_cast<double>(o.status_every);
            last_frames = frames;
            std::fprintf(stderr,
                         "%s %s: frames %u (%.0f/s) sets %u bad-sum %u skipped %u queries %u "
                         "(unanswered %u, repeats %u) cmds %u uart %s\n",
                         kProg, peer_text(o.listen).c_str(), frames, rate,
                         core.counter(flextrack::kSetsCompleted), core.counter(flextrack::kBadChecksums),
                         core.counter(flextrack::kSkippedBytes), core.counter(flextrack::kQueries),
                         core.counter(flextrack::kQueriesUnanswered), core.counter(flextrack::kRepeatReplies),
                         core.counter(flextrack::kCommandsForwarded), uart.open() ? "open" : "closed");
            next_status = now + status_ms;
        }

        uint32_t timeout = core.ms_until_due(now);
        uint32_t t2 = uart.maintain(now);
        if (t2 < timeout) timeout = t2;
        if (!o.quiet) {
            int32_t s = static_cast<int32_t>(next_status - now);
            uint32_t left = s > 0 ? static_cast<uint32_t>(s) : 0;
            if (left < timeout) timeout = left;
        }
        pollfd fds[2];
        int nfds = 0;
        fds[nfds++] = pollfd{sock, POLLIN, 0};
        int uart_index = -1;
        if (uart.open()) {
            uart_index = nfds;
            fds[nfds++] = pollfd{uart.fd(), POLLIN, 0};
        }
        int r = poll(fds, static_cast<nfds_t>(nfds), static_cast<int>(timeout));
        if (r < 0) {
            if (errno == EINTR) continue;
            fail("poll: %s", std::strerror(errno));
        }
        if (fds[0].revents & POLLIN) {
            for (int k = 0; k < 64; ++k) {
                sockaddr_in from;
                socklen_t flen = sizeof from;
                ssize_t m = recvfrom(sock, in, sizeof in, 0, reinterpret_cast<sockaddr*>(&from), &flen);
                if (m < 0) break;
                if (lose()) continue;
                flextrack::Peer peer(ntohl(from.sin_addr.s_addr), ntohs(from.sin_port));
                flextrack::DatagramResult res =
                    core.handle_datagram(in, static_cast<size_t>(m), peer, now_ms(), out, sizeof out);
                if (res.reply_len) send_to(out, res.reply_len, peer);
            }
        }
        if (uart_index >= 0 && (fds[uart_index].revents & (POLLIN | POLLHUP | POLLERR))) uart.read_into(core);
    }
    if (!o.quiet)
        std::fprintf(stderr, "%s: stopped (frames %u, queries %u, command bytes dropped %llu, sends refused %llu, datagrams dropped by --drop-percent %llu)\n",
                     kProg, core.counter(flextrack::kFramesAccepted), core.counter(flextrack::kQueries),
                     static_cast<unsigned long long>(uart.dropped()),
                     static_cast<unsigned long long>(refused_sends),
                     static_cast<unsigned long long>(dropped_datagrams));
    close(sock);
    return 0;
}
