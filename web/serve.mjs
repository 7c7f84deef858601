// A static file server for the page (make web): the repository root, so the page reads
// assets/mjcf/ and web/gen/ where they are. Nothing but files; / goes to /web/.
// Usage: node web/serve.mjs [port] (default 8000; 0: any free port).
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".mjs": "text/javascript",
                ".json": "application/json", ".wasm": "application/wasm", ".xml": "text/xml",
                ".png": "image/png", ".css": "text/css" };

/** Serve ROOT on 127.0.0.1:port; resolves to the http.Server once it listens. */
export function serve(port = 8000, host = "127.0.0.1") {
  const server = http.createServer((req, res) => {
    const url = new URL(req.url, "http://x");
    if (url.pathname === "/") {
      res.writeHead(302, { Location: "/web/" }).end();
      return;
    }
    let file = path.join(ROOT, decodeURIComponent(url.pathname));
    if (!file.startsWith(ROOT + path.sep)) {
      res.writeHead(403).end();
      return;
    }
    if (fs.existsSync(file) && fs.statSync(file).isDirectory()) file = path.join(file, "index.html");
    fs.readFile(file, (err, body) => {
      if (err) {
        res.writeHead(404).end("not found");
        return;
      }
      res.writeHead(200, { "Content-Type": TYPES[path.extname(file)] || "application/octet-stream",
                           "Cache-Control": "no-cache" }).end(body);
    });
  });
  return new Promise((resolve, reject) => {
    server.once("error", reject);
    server.listen(port, host, () => resolve(server));
  });
}

if (process.argv[1] === fileURLToPath(import.meta.url)) {
  const port = process.argv[2] === undefined ? 8000 : Number(process.argv[2]);
  if (!Number.isInteger(port) || port < 0 || port > 65535) {
    console.error(`error: port must be an integer in [0, 65535], got ${process.argv[2]}`);
    process.exit(2);
  }
  serve(port).then((s) => console.log(`serving http://127.0.0.1:${s.address().port}/web/ (Ctrl-C stops)`),
    (err) => { console.error(`error: cannot listen on port ${port}: ${err.code || err.message}`); process.exit(2); });
}
