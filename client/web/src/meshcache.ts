// Meshes cached by content hash in IndexedDB (docs/PROTOCOL.md, "Mesh hashes"), so a page keeps
// them across sessions and servers. Any failure (private mode, quota) only means "ask the server".
import type { Mesh, MeshStore } from "./session.js";

export class IndexedDbMeshes implements MeshStore {
  private db: Promise<IDBDatabase | null>;
  constructor(name = "vworld-meshes") {
    this.db = new Promise((resolve) => {
      if (typeof indexedDB === "undefined") return resolve(null);
      const open = indexedDB.open(name, 1);
      open.onupgradeneeded = () => open.result.createObjectStore("meshes");
      open.onsuccess = () => resolve(open.result);
      open.onerror = () => resolve(null);
    });
  }
  async get(hash: bigint): Promise<Mesh | undefined> {
    const db = await this.db;
    if (!db) return undefined;
    return new Promise((resolve) => {
      const req = db.transaction("meshes").objectStore("meshes").get(hash.toString(16));
      req.onsuccess = () => {
        const v = req.result as { vertices: Float32Array; indices: Uint32Array } | undefined;
        resolve(v ? { hash, vertices: v.vertices, indices: v.indices } : undefined);
      };
      req.onerror = () => resolve(undefined);
    });
  }
  async put(mesh: Mesh): Promise<void> {
    const db = await this.db;
    if (!db) return;
    const tx = db.transaction("meshes", "readwrite");
    tx.objectStore("meshes").put({ vertices: mesh.vertices, indices: mesh.indices }, mesh.hash.toString(16));
  }
}
