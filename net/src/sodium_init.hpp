#pragma once
// libsodium's one-time initialisation, shared by the protocol core's crypto (internal).
namespace vw::net {
void ensure_sodium();  // thread-safe, once; aborts if libsodium cannot start
}
