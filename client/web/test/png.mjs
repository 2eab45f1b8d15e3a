// A small PNG reader for the browser test's screenshots: 8-bit RGB or RGBA, not interlaced.
import { inflateSync } from "node:zlib";

export const PNG = {
  decode(bytes) {
    const buf = Buffer.from(bytes);
    const sig = [137, 80, 78, 71, 13, 10, 26, 10];
    if (!sig.every((b, i) => buf[i] === b)) throw new Error("png: not a PNG");
    let at = 8, width = 0, height = 0, type = 0;
    const idat = [];
    while (at < buf.length) {
      const len = buf.readUInt32BE(at), kind = buf.toString("latin1", at + 4, at + 8);
      const body = buf.subarray(at + 8, at + 8 + len);
      if (kind === "IHDR") {
        width = body.readUInt32BE(0);
        height = body.readUInt32BE(4);
        type = body[9];
        if (body[8] !== 8 || (type !== 2 && type !== 6) || body[12] !== 0) throw new Error("png: only 8-bit RGB(A), not interlaced");
      } else if (kind === "IDAT") idat.push(body);
      at += 12 + len;
    }
    const bpp = type === 6 ? 4 : 3, stride = width * bpp;
    const raw = inflateSync(Buffer.concat(idat));
    const out = Buffer.alloc(height * stride);
    for (let y = 0; y < height; ++y) {
      const f = raw[y * (stride + 1)];
      const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
      for (let x = 0; x < stride; ++x) {
        const left = x >= bpp ? out[y * stride + x - bpp] : 0;
        const up = y > 0 ? out[(y - 1) * stride + x] : 0;
        const ul = x >= bpp && y > 0 ? out[(y - 1) * stride + x - bpp] : 0;
        let v = src[x];
        if (f === 1) v += left;
        else if (f === 2) v += up;
        else if (f === 3) v += (left + up) >> 1;
        else if (f === 4) {
          const p = left + up - ul, pa = Math.abs(p - left), pb = Math.abs(p - up), pc = Math.abs(p - ul);
          v += pa <= pb && pa <= pc ? left : pb <= pc ? up : ul;
        }
        out[y * stride + x] = v & 255;
      }
    }
    return {
      width, height,
      pixel(x, y) {
        const i = y * stride + x * bpp;
        return [out[i], out[i + 1], out[i + 2], bpp === 4 ? out[i + 3] : 255];
      },
    };
  },
};
