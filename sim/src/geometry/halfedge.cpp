#include "vw/geometry/halfedge.hpp"

#include <algorithm>

namespace vw {

namespace {

// Counting sort of items into buckets; start gets bucket_count + 1 offsets.
template <class KeyOf>
void bucket_sort(std::uint32_t bucket_count, std::uint32_t item_count, KeyOf key_of,
                 std::vector<std::uint32_t>& start, std::vector<std::uint32_t>& items) {
  start.assign(std::size_t{bucket_count} + 1, 0);
  for (std::uint32_t i = 0; i < item_count; ++i) {
    std::uint32_t k = key_of(i);
    if (k != kInvalidIndex) ++start[k + 1];
  }
  for (std::uint32_t b = 0; b < bucket_count; ++b) start[b + 1] += start[b];
  items.resize(start[bucket_count]);
  std::vector<std::uint32_t> fill(start.begin(), start.end() - 1);
  for (std::uint32_t i = 0; i < item_count; ++i) {
    std::uint32_t k = key_of(i);
    if (k != kInvalidIndex) items[fill[k]++] = i;
  }
}

void sort_unique(std::vector<std::uint32_t>& v) {
  std::sort(v.begin(), v.end());
  v.erase(std::unique(v.begin(), v.end()), v.end());
}

}  // namespace

Result<HalfEdgeMesh> HalfEdgeMesh::build(const Mesh& mesh) {
  if (auto ok = validate_mesh(mesh); !ok) return std::unexpected(ok.error());
  HalfEdgeMesh m;
  const auto nf = static_cast<std::uint32_t>(mesh.triangles.size());
  const auto nv = static_cast<std::uint32_t>(mesh.vertices.size());
  const std::uint32_t nh = 3 * nf;
  m.face_count_ = nf;
  m.origin_.resize(nh);
  for (std::uint32_t f = 0; f < nf; ++f) {
    const Triangle& t = mesh.triangles[f];
    for (std::uint32_t k = 0; k < 3; ++k) m.origin_[3 * f + k] = t[k];
    if (t[0] == t[1] || t[1] == t[2] || t[2] == t[0]) ++m.stats_.degenerate_faces;
  }
  m.twin_.assign(nh, kInvalidIndex);

  // Pair half-edges: bucket by the smaller endpoint (O(n)), then sort each bucket by the larger
  // endpoint; buckets are vertex degrees, so this is O(n log d). Self-loops (a -> a) stay unpaired.
  auto lo = [&](std::uint32_t h) {
    std::uint32_t a = m.origin_[h], b = m.origin_[h % 3 == 2 ? h - 2 : h + 1];
    return a == b ? kInvalidIndex : std::min(a, b);
  };
  auto hi = [&](std::uint32_t h) {
    return std::max(m.origin_[h], m.origin_[h % 3 == 2 ? h - 2 : h + 1]);
  };
  std::vector<std::uint32_t> start, order;
  bucket_sort(nv, nh, lo, start, order);
  std::vector<std::uint64_t> keyed;
  std::vector<std::uint32_t> boundary_faces_he;  // face half-edges that get a boundary twin
  for (std::uint32_t v = 0; v < nv; ++v) {
    const std::uint32_t b = start[v], e = start[v + 1];
    if (b == e) continue;
    keyed.clear();
    for (std::uint32_t i = b; i < e; ++i) {
      keyed.push_back((std::uint64_t{hi(order[i])} << 32) | order[i]);
    }
    std::sort(keyed.begin(), keyed.end());
    for (std::size_t i = 0; i < keyed.size();) {
      std::size_t j = i + 1;
      while (j < keyed.size() && (keyed[j] >> 32) == (keyed[i] >> 32)) ++j;
      const auto h0 = static_cast<std::uint32_t>(keyed[i]);
      ++m.stats_.edges;
      if (j - i == 1) {
        boundary_faces_he.push_back(h0);
      } else {
        const auto h1 = static_cast<std::uint32_t>(keyed[i + 1]);
        if (j - i == 2 && m.origin_[h0] != m.origin_[h1]) {
          m.twin_[h0] = h1;
          m.twin_[h1] = h0;
        } else {
          // No unique pairing: remember every face half-edge on this edge for the queries.
          if (j - i == 2) {
            ++m.stats_.misoriented_edges;
          } else {
            ++m.stats_.nonmanifold_edges;
          }
          if (m.group_start_.empty()) m.group_start_.push_back(0);
          const auto group = static_cast<std::uint32_t>(m.group_start_.size() - 1);
          for (std::size_t k = i; k < j; ++k) {
            const auto h = static_cast<std::uint32_t>(keyed[k]);
            m.twin_[h] = kGroupTag | group;
            m.group_members_.push_back(h);
          }
          m.group_start_.push_back(static_cast<std::uint32_t>(m.group_members_.size()));
        }
      }
      i = j;
    }
  }
  m.stats_.boundary_edges = static_cast<std::uint32_t>(boundary_faces_he.size());

  // Boundary half-edges: the missing twin of each one-sided edge, running the other way.
  const auto nb = static_cast<std::uint32_t>(boundary_faces_he.size());
  m.origin_.resize(std::size_t{nh} + nb);
  m.twin_.resize(std::size_t{nh} + nb);
  for (std::uint32_t i = 0; i < nb; ++i) {
    const std::uint32_t h = boundary_faces_he[i], b = nh + i;
    m.origin_[b] = m.origin_[h % 3 == 2 ? h - 2 : h + 1];
    m.twin_[b] = h;
    m.twin_[h] = b;
  }

  // Vertex -> corners (one face half-edge per face using the vertex, even if repeated in it).
  bucket_sort(
      nv, nh,
      [&](std::uint32_t h) {
        const Triangle& t = mesh.triangles[h / 3];
        const std::uint32_t k = h % 3;
        for (std::uint32_t j = 0; j < k; ++j) {
          if (t[j] == t[k]) return kInvalidIndex;
        }
        return t[k];
      },
      m.corner_start_, m.corners_);

  // Boundary loops: next(b) leaves target(b) = u; rotate about u through faces until the
  // boundary is reached. A non-manifold edge on the way leaves next invalid.
  m.boundary_next_.assign(nb, kInvalidIndex);
  m.boundary_prev_.assign(nb, kInvalidIndex);
  for (std::uint32_t i = 0; i < nb; ++i) {
    const std::uint32_t u = m.origin_[m.twin_[nh + i]];
    const std::uint32_t limit = m.corner_start_[u + 1] - m.corner_start_[u] + 1;
    std::uint32_t x = m.twin_[nh + i];
    for (std::uint32_t step = 0; step < limit; ++step) {
      const std::uint32_t t = m.twin(x % 3 == 0 ? x + 2 : x - 1);
      if (t == kInvalidIndex) break;
      if (t >= nh) {
        m.boundary_next_[i] = t;
        m.boundary_prev_[t - nh] = nh + i;
        break;
      }
      x = t;
    }
  }

  // Outgoing half-edge per vertex, boundary first so a walk from it sweeps the whole fan.
  m.vertex_out_.assign(nv, kInvalidIndex);
  for (std::uint32_t v = 0; v < nv; ++v) {
    if (m.corner_start_[v] != m.corner_start_[v + 1]) {
      m.vertex_out_[v] = m.corners_[m.corner_start_[v]];
      ++m.stats_.referenced_vertices;
    }
  }
  std::vector<std::uint8_t> boundary_out(nv, 0);
  for (std::uint32_t b = nh; b < nh + nb; ++b) {
    m.vertex_out_[m.origin_[b]] = b;
    if (boundary_out[m.origin_[b]] < 2) ++boundary_out[m.origin_[b]];
  }

  // A vertex is manifold when one walk around it (x -> next(twin(x))) meets all its faces.
  for (std::uint32_t v = 0; v < nv; ++v) {
    const std::uint32_t faces = m.corner_start_[v + 1] - m.corner_start_[v];
    if (faces == 0) continue;
    std::uint32_t x = m.vertex_out_[v];
    const bool open = x >= nh;
    if (open) x = m.next(m.twin_[x]);
    const std::uint32_t first = x;
    std::uint32_t seen = 0;
    bool broken = boundary_out[v] > 1;
    while (!broken && seen <= faces) {
      ++seen;
      const std::uint32_t t = m.twin(x);
      if (t == kInvalidIndex || m.origin_[x] == m.origin_[m.next(x)]) {
        broken = true;
      } else if (t >= nh) {
        broken = !open;
        break;
      } else {
        x = m.next(t);
        if (x == first) {
          broken = open;
          break;
        }
      }
    }
    if (broken || seen != faces) ++m.stats_.nonmanifold_vertices;
  }

  std::vector<std::uint8_t> visited(nb, 0);
  for (std::uint32_t i = 0; i < nb; ++i) {
    if (visited[i]) continue;
    std::uint32_t b = nh + i;
    while (b != kInvalidIndex && !visited[b - nh]) {
      visited[b - nh] = 1;
      b = m.boundary_next_[b - nh];
    }
    if (b == nh + i) ++m.stats_.boundary_loops;
  }
  return m;
}

void HalfEdgeMesh::edge_adjacent_faces(std::uint32_t f, std::vector<std::uint32_t>& out) const {
  out.clear();
  for (std::uint32_t k = 0; k < 3; ++k) {
    const std::uint32_t t = twin_[3 * f + k];
    if ((t & kGroupTag) != 0 && t != kInvalidIndex) {
      const std::uint32_t g = t & ~kGroupTag;
      for (std::uint32_t i = group_start_[g]; i < group_start_[g + 1]; ++i) {
        if (group_members_[i] / 3 != f) out.push_back(group_members_[i] / 3);
      }
    } else if (t != kInvalidIndex && !is_boundary(t) && t / 3 != f) {
      out.push_back(t / 3);
    }
  }
  sort_unique(out);
}

void HalfEdgeMesh::vertex_adjacent_faces(std::uint32_t f, std::vector<std::uint32_t>& out) const {
  out.clear();
  for (std::uint32_t k = 0; k < 3; ++k) {
    const std::uint32_t v = origin_[3 * f + k];
    for (std::uint32_t h : vertex_corners(v)) {
      if (h / 3 != f) out.push_back(h / 3);
    }
  }
  sort_unique(out);
}

void HalfEdgeMesh::faces_around_vertex(std::uint32_t v, std::vector<std::uint32_t>& out) const {
  out.clear();
  for (std::uint32_t h : vertex_corners(v)) out.push_back(h / 3);
  std::sort(out.begin(), out.end());
}

void HalfEdgeMesh::one_ring(std::uint32_t v, std::vector<std::uint32_t>& out) const {
  out.clear();
  for (std::uint32_t h : vertex_corners(v)) {
    const std::uint32_t base = h - h % 3;
    for (std::uint32_t k = 0; k < 3; ++k) {
      if (origin_[base + k] != v) out.push_back(origin_[base + k]);
    }
  }
  sort_unique(out);
}

}  // namespace vw
