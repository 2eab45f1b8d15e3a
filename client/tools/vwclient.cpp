// vwclient: a thin client's command line. `matrices` prints the viewing chain a client builds
// for its own display and eyes: T_eye, T_can, T_vp, T_left, T_right and the full chains.
// `connect` joins a server and prints a status line about once a second (or poses as JSON
// lines), optionally walking (--walk, across a region border: it follows the Redirect) and
// reconnecting through a region directory when its server dies (--directory); `render` joins,
// waits, and writes the world as its eye sees it to a PNG.
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>

#include <CLI/CLI.hpp>

#include "cli_util.hpp"
#include "vw/client/connection.hpp"
#include "vw/client/motion.hpp"
#include "vw/client/render.hpp"
#include "vw/geometry/viewing.hpp"

namespace {

struct MatricesArgs {
  std::string pose, eye, target, up, fov_y, fov, convention = "book";
  double near_dist = 0, far_dist = 0, ipd = vw::kDefaultIpd;
  int width = 0, height = 0;
};

vw::Result<vw::Pose> parse_eye_pose(const MatricesArgs& a) {
  using vw::cli::parse_list;
  const bool look = !a.eye.empty() || !a.target.empty() || !a.up.empty();
  if (a.pose.empty() == !look) {
    return vw::fail("give either --pose, or all of --eye, --target and --up");
  }
  if (!a.pose.empty()) {
    auto v = parse_list("--pose", a.pose, 7);
    if (!v) return std::unexpected(v.error());
    auto q = vw::normalize({(*v)[0], (*v)[1], (*v)[2], (*v)[3]});
    if (!q) return vw::fail("--pose: " + q.error().message);
    return vw::Pose{*q, {(*v)[4], (*v)[5], (*v)[6]}};
  }
  if (a.eye.empty() || a.target.empty() || a.up.empty()) {
    return vw::fail("a look-at needs all of --eye, --target and --up");
  }
  auto e = parse_list("--eye", a.eye, 3);
  if (!e) return std::unexpected(e.error());
  auto t = parse_list("--target", a.target, 3);
  if (!t) return std::unexpected(t.error());
  auto u = parse_list("--up", a.up, 3);
  if (!u) return std::unexpected(u.error());
  return vw::look_at_pose({(*e)[0], (*e)[1], (*e)[2]}, {(*t)[0], (*t)[1], (*t)[2]},
                          {(*u)[0], (*u)[1], (*u)[2]});
}

vw::Result<vw::Frustum> parse_frustum(const MatricesArgs& a) {
  const auto near_d = static_cast<float>(a.near_dist), far_d = static_cast<float>(a.far_dist);
  if (a.fov_y.empty() == a.fov.empty()) return vw::fail("give exactly one of --fov-y and --fov");
  if (!(a.near_dist > 0)) return vw::fail("--near must be a positive distance");
  if (!(a.far_dist > a.near_dist)) return vw::fail("--far must be greater than --near");
  if (!a.fov_y.empty()) {
    auto v = vw::cli::parse_list("--fov-y", a.fov_y, 1);
    if (!v) return std::unexpected(v.error());
    const float aspect = static_cast<float>(a.width) / static_cast<float>(a.height);
    auto f = vw::symmetric_frustum(vw::radians((*v)[0]), aspect, near_d, far_d);
    if (!f) return vw::fail("--fov-y: " + f.error().message);
    return *f;
  }
  auto v = vw::cli::parse_list("--fov", a.fov, 4);
  if (!v) return std::unexpected(v.error());
  auto f = vw::asymmetric_frustum(vw::radians((*v)[0]), vw::radians((*v)[1]), vw::radians((*v)[2]),
                                  vw::radians((*v)[3]), near_d, far_d);
  if (!f) return vw::fail("--fov: " + f.error().message);
  return *f;
}

int run_matrices(const MatricesArgs& a) {
  auto fail = [](const std::string& m) {
    return vw::cli::error_exit("vwclient", "matrices: " + m);
  };
  if (a.width <= 0 || a.height <= 0) return fail("--width and --height must be positive pixels");
  if (!(a.ipd >= 0 && a.ipd < 1)) return fail("--ipd must be a distance in metres in [0, 1)");
  vw::Convention conv;
  if (a.convention == "book") {
    conv = vw::Convention::Book;
  } else if (a.convention == "opengl") {
    conv = vw::Convention::OpenGL;
  } else if (a.convention == "vulkan") {
    conv = vw::Convention::Vulkan;
  } else {
    return fail("--convention must be book, opengl or vulkan, not '" + a.convention + "'");
  }
  auto pose = parse_eye_pose(a);
  if (!pose) return fail(pose.error().message);
  auto frustum = parse_frustum(a);
  if (!frustum) return fail(frustum.error().message);

  const vw::ViewChain v =
      vw::view_chain(*pose, *frustum, a.width, a.height, static_cast<float>(a.ipd), conv);
  using vw::cli::rows;
  nlohmann::ordered_json out;
  out["eye"] = rows(v.eye);
  out["canonical"] = rows(v.canonical);
  out["viewport"] = rows(v.viewport);
  out["left"] = rows(v.left);
  out["right"] = rows(v.right);
  out["chain"] = {{"cyclopean", rows(v.cyclopean_chain())},
                  {"left", rows(v.left_chain())},
                  {"right", rows(v.right_chain())}};
  std::cout << out.dump() << "\n";
  return 0;
}

// ---- connect / render ----

struct NetArgs {
  std::string server = "127.0.0.1:7777", name = "vwclient", out, eye, target, trace, token;
  std::string walk, directory;
  bool tcp_only = false, dump = false, stereo = false;
  double duration = 0, at = 1.0, speed = 1.4;
  int width = 640, height = 360;
};

int net_fail(const std::string& cmd, const std::string& m) {
  return vw::cli::error_exit("vwclient", cmd + ": " + m);
}

std::string pose_json(const vw::Pose& p) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "[%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g]", double(p.q.a),
                double(p.q.b), double(p.q.c), double(p.q.d), double(p.p.x), double(p.p.y),
                double(p.p.z));
  return buf;
}

// The head walks from where it starts along (dx, dz) in a straight line at `speed`, then stands
// there (the hands as at spawn). Across a region border the Connection follows the Redirect and
// keeps this source going, so the walk goes on on the next region's server.
struct LineWalk final : vw::client::PoseSource {
  LineWalk(const vw::Pose& start, float dx, float dz, float speed)
      : from(start), delta(dx, 0.0f, dz), seconds(glm::length(delta) / speed) {}
  vw::client::AvatarPose sample(double t) override {
    vw::Pose head = from;
    const double f = seconds > 0 ? std::min(t / double(seconds), 1.0) : 1.0;
    head.p += delta * static_cast<float>(f);
    return vw::client::spawn_avatar(head);
  }
  vw::Pose from;
  vw::Vec3 delta;
  float seconds;
};

int run_connect(const NetArgs& a) {
  const std::string cmd = "connect";
  auto addr = vw::client::ServerAddress::parse(a.server);
  if (!addr) return net_fail(cmd, addr.error().message);
  if (!(a.duration >= 0 && a.duration <= 86400)) {
    return net_fail(cmd, "--duration must be in [0, 86400] seconds (0: until the server closes)");
  }
  std::shared_ptr<vw::client::PoseSource> source;
  if (!a.trace.empty() && !a.walk.empty()) return net_fail(cmd, "give --trace or --walk, not both");
  if (!a.trace.empty()) {
    auto t = vw::client::TraceMotion::load(a.trace);
    if (!t) return net_fail(cmd, "--trace: " + t.error().message);
    source = *t;
  }
  std::optional<std::vector<float>> walk;
  if (!a.walk.empty()) {
    auto w = vw::cli::parse_list("--walk", a.walk, 2);
    if (!w) return net_fail(cmd, w.error().message + " (--walk DX,DZ: metres from the spawn)");
    if (!(a.speed > 0 && a.speed <= 5)) {
      return net_fail(cmd, "--speed must be in (0, 5] m/s (the server allows a head 10 m/s)");
    }
    walk = *w;
  }
  std::vector<vw::client::ServerAddress> directory;
  if (!a.directory.empty()) {
    auto d = vw::client::ServerAddress::parse_list(a.directory, "--directory");
    if (!d) return net_fail(cmd, d.error().message);
    directory = *d;
  }
  vw::client::ClientOptions o;
  o.name = a.name;
  o.auth_token = a.token;
  o.tcp_only = a.tcp_only;
  auto c = vw::client::Connection::connect(*addr, o);
  if (!c) return net_fail(cmd, c.error().message);
  auto& conn = **c;
  if (!directory.empty()) conn.set_directory(directory);
  // A walk starts where this server put the avatar; after a reconnection through the directory
  // (a new avatar at the new server's spawn) it starts again from there.
  auto start_walk = [&](vw::client::ClientSession& s) {
    if (walk) {
      s.set_pose_source(std::make_shared<LineWalk>(s.spawn(), (*walk)[0], (*walk)[1],
                                                   static_cast<float>(a.speed)));
    } else if (source) {
      s.set_pose_source(source);
    }
  };
  start_walk(conn.session());
  (void)conn.session().take_events();  // the initial catalogue's model_added: summarised below
  std::fprintf(stderr, "vwclient: joined %s as client %llu (%s), %zu models\n", addr->str().c_str(),
               static_cast<unsigned long long>(conn.session().client_id()),
               conn.session().tcp_only() ? "TCP only" : "UDP snapshots",
               conn.session().models().size());
  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  const auto end = a.duration > 0 ? t0 + std::chrono::microseconds(std::int64_t(a.duration * 1e6))
                                  : Clock::time_point::max();
  auto last = t0;
  auto prev = conn.session().stats();
  std::uint64_t redirects = 0, reconnects = 0;
  std::string region, redirect_failure;
  // The session shown changes on a Redirect or a reconnection: read it anew every poll.
  while (Clock::now() < end && !(conn.closed() && !conn.finding_region())) {
    conn.poll(std::chrono::milliseconds(a.dump ? 50 : 100));
    auto& s = conn.session();
    if (conn.redirects_followed() != redirects || conn.directory_reconnects() != reconnects) {
      const bool redirected = conn.redirects_followed() != redirects;
      redirects = conn.redirects_followed();
      reconnects = conn.directory_reconnects();
      if (!redirected) start_walk(s);
      (void)s.take_events();  // the new server's initial catalogue: summarised here
      std::fprintf(stderr, "vwclient: %s %s as client %llu, %zu models\n",
                   redirected ? "redirected to" : "reconnected through the directory to",
                   conn.server().str().c_str(), static_cast<unsigned long long>(s.client_id()),
                   s.models().size());
      prev = s.stats();
    }
    if (conn.region_name() != region && !conn.region_name().empty()) {
      region = conn.region_name();
      std::fprintf(stderr, "vwclient: in region %s (server %s)\n", region.c_str(),
                   conn.server().str().c_str());
    }
    if (!conn.redirect_failure().empty() && conn.redirect_failure() != redirect_failure) {
      redirect_failure = conn.redirect_failure();
      std::fprintf(stderr, "vwclient: %s\n", redirect_failure.c_str());
    }
    const auto now = Clock::now();
    const std::int64_t now_us = vw::client::Connection::now_us();
    for (const auto& e : s.take_events()) {
      if (e.kind != vw::client::EventKind::Disconnected) {
        std::fprintf(stderr, "vwclient: %s %llu %s\n", vw::client::event_name(e.kind),
                     static_cast<unsigned long long>(e.model_id), e.reason.c_str());
      }
    }
    if (a.dump) {
      const auto st = s.server_time(now_us);
      for (const auto& mp : s.poses_at(now_us)) {
        std::printf("{\"t_us\":%lld,\"model_id\":%llu,\"name\":\"%s\",\"pose\":%s}\n",
                    static_cast<long long>(st), static_cast<unsigned long long>(mp.model_id),
                    s.models().at(mp.model_id).name.c_str(), pose_json(mp.pose).c_str());
      }
    }
    const double dt = std::chrono::duration<double>(now - last).count();
    if (dt >= 1.0) {
      const auto& st = s.stats();
      const double snaps = double(st.ticks_completed - prev.ticks_completed) / dt;
      const double down = double(st.bytes_down - prev.bytes_down) * 8 / 1000 / dt;
      const double up = double(st.bytes_up - prev.bytes_up) * 8 / 1000 / dt;
      std::fprintf(a.dump ? stderr : stdout,
                   "status: rtt %.2f ms, %.1f snapshots/s, %.1f kbit/s down, %.1f kbit/s up, "
                   "interp delay %.1f ms, %zu/%zu models in view, tick %u, head at (%.2f, "
                   "%.2f, %.2f)\n",
                   s.rtt().rtt_us() / 1000, snaps, down, up,
                   double(s.interpolation_delay_us()) / 1000, s.models_in_view(now_us),
                   s.models().size(), s.latest_tick().value_or(0), double(s.avatar_pose().head.p.x),
                   double(s.avatar_pose().head.p.y), double(s.avatar_pose().head.p.z));
      std::fflush(stdout);
      prev = st;
      last = now;
    }
  }
  if (conn.closed()) {
    const std::string why = conn.directory_failure().empty()
                                ? ""
                                : " (the directory: " + conn.directory_failure() + ")";
    return net_fail(cmd, "disconnected: " + conn.session().close_reason() + why);
  }
  conn.close("vwclient done");
  return 0;
}

int run_render(const NetArgs& a) {
  const std::string cmd = "render";
  auto addr = vw::client::ServerAddress::parse(a.server);
  if (!addr) return net_fail(cmd, addr.error().message);
  if (a.out.empty()) return net_fail(cmd, "--out FILE.png is required");
  if (a.width <= 0 || a.height <= 0 || a.width > 8192 || a.height > 8192) {
    return net_fail(cmd, "--width and --height must be in 1..8192 pixels");
  }
  if (!(a.at >= 0 && a.at <= 3600)) return net_fail(cmd, "--at must be in [0, 3600] seconds");
  if (a.eye.empty() != a.target.empty())
    return net_fail(cmd, "give both --eye and --target, or neither");
  std::optional<vw::Pose> look;
  if (!a.eye.empty()) {
    auto e = vw::cli::parse_list("--eye", a.eye, 3);
    if (!e) return net_fail(cmd, e.error().message);
    auto t = vw::cli::parse_list("--target", a.target, 3);
    if (!t) return net_fail(cmd, t.error().message);
    auto p = vw::look_at_pose({(*e)[0], (*e)[1], (*e)[2]}, {(*t)[0], (*t)[1], (*t)[2]}, {0, 1, 0});
    if (!p) return net_fail(cmd, "--eye/--target: " + p.error().message);
    look = *p;
  }
  vw::client::ClientOptions o;
  o.name = a.name;
  o.auth_token = a.token;
  o.tcp_only = a.tcp_only;
  o.display.width = a.width;
  o.display.height = a.height;
  auto c = vw::client::Connection::connect(*addr, o);
  if (!c) return net_fail(cmd, c.error().message);
  auto& s = (*c)->session();
  if (look) s.set_head(*look);
  (*c)->poll(std::chrono::milliseconds(static_cast<std::int64_t>(a.at * 1000)));
  if (s.closed()) return net_fail(cmd, "disconnected: " + s.close_reason());
  auto viewer = s.viewer();
  if (!viewer) return net_fail(cmd, viewer.error().message);
  const auto drawables = s.drawables(vw::client::Connection::now_us());
  vw::client::RenderOptions ro;
  ro.stereo = a.stereo;
  vw::client::RenderStats rs;
  const auto img = vw::client::render(drawables, *viewer, ro, &rs);
  if (auto w = vw::client::write_png(a.out, img); !w) return net_fail(cmd, w.error().message);
  std::fprintf(stderr, "vwclient: wrote %s (%dx%d, %zu models, %zu triangles, %zu pixels drawn)\n",
               a.out.c_str(), img.width, img.height, drawables.size(), rs.triangles, rs.pixels);
  (*c)->close("vwclient done");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vwclient: a thin client of the virtual world"};
  app.require_subcommand(1);
  int status = 0;

  auto m = std::make_shared<MatricesArgs>();
  CLI::App* cmd = app.add_subcommand("matrices", "Print the viewing matrices for one eye pose");
  cmd->add_option("--pose", m->pose, "Head pose QW,QX,QY,QZ,PX,PY,PZ");
  cmd->add_option("--eye", m->eye, "Look-at: eye position X,Y,Z");
  cmd->add_option("--target", m->target, "Look-at: point looked at X,Y,Z");
  cmd->add_option("--up", m->up, "Look-at: up direction X,Y,Z");
  cmd->add_option("--fov-y", m->fov_y, "Symmetric frustum: vertical field of view, degrees");
  cmd->add_option("--fov", m->fov, "Asymmetric frustum: LEFT,RIGHT,UP,DOWN degrees (OpenXR)");
  cmd->add_option("--near", m->near_dist, "Near plane distance (positive)")->required();
  cmd->add_option("--far", m->far_dist, "Far plane distance (positive)")->required();
  cmd->add_option("--width", m->width, "Display width in pixels")->required();
  cmd->add_option("--height", m->height, "Display height in pixels")->required();
  cmd->add_option("--ipd", m->ipd, "Interpupillary distance in metres (default 0.064)");
  cmd->add_option("--convention", m->convention, "book (default), opengl or vulkan");
  cmd->callback([m, &status] { status = run_matrices(*m); });

  auto n = std::make_shared<NetArgs>();
  CLI::App* conn = app.add_subcommand("connect", "Join a server and print a live status line");
  conn->add_option("--server", n->server, "Server HOST:PORT (default 127.0.0.1:7777)");
  conn->add_option("--name", n->name, "Client name (default vwclient)");
  conn->add_option("--token", n->token, "Connect token for a closed server (vwtoken prints one)");
  conn->add_flag("--tcp-only", n->tcp_only, "Snapshots and inputs over TCP, no UDP");
  conn->add_option("--duration", n->duration, "Seconds to stay (default 0: until closed)");
  conn->add_flag("--dump", n->dump, "Print every model's pose as JSON lines (status to stderr)");
  conn->add_option("--trace", n->trace, "Head and hands from a JSON-lines trace file");
  conn->add_option("--walk", n->walk,
                   "Walk DX,DZ metres from the spawn in a straight line, then stand (a region "
                   "border crossed on the way: the client follows the Redirect)");
  conn->add_option("--speed", n->speed, "Walking speed for --walk in m/s (default 1.4)");
  conn->add_option("--directory", n->directory,
                   "Region servers' HTTP HOST:PORT,...: when the server dies, ask GET /directory "
                   "where its region is served now and reconnect there (for 30 s)");
  conn->callback([n, &status] { status = run_connect(*n); });

  auto r = std::make_shared<NetArgs>();
  CLI::App* ren = app.add_subcommand("render", "Join a server and write what the eye sees");
  ren->add_option("--server", r->server, "Server HOST:PORT (default 127.0.0.1:7777)");
  ren->add_option("--name", r->name, "Client name (default vwclient)");
  ren->add_option("--token", r->token, "Connect token for a closed server (vwtoken prints one)");
  ren->add_flag("--tcp-only", r->tcp_only, "Snapshots over TCP, no UDP");
  ren->add_option("--out", r->out, "PNG file to write")->required();
  ren->add_flag("--stereo", r->stereo, "Left and right eye side by side");
  ren->add_option("--width", r->width, "Pixels per eye (default 640)");
  ren->add_option("--height", r->height, "Pixels (default 360)");
  ren->add_option("--at", r->at, "Seconds to wait after joining (default 1)");
  ren->add_option("--eye", r->eye, "Eye position X,Y,Z (default: the spawn)");
  ren->add_option("--target", r->target, "Point looked at X,Y,Z (with --eye)");
  ren->callback([r, &status] { status = run_render(*r); });

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  return status;
}
