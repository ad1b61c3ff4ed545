"""A minimal Hugging Face Hub on 127.0.0.1 for testing ``push_to_hub`` end to end.

It speaks the routes that ``LeRobotDataset.push_to_hub`` (huggingface_hub 1.x) calls: repo
creation, branch creation, README metadata validation, preupload (every file answered ``"regular"``
so its bytes arrive inlined in the commit), the NDJSON commit, and tag deletion / creation. Files
are kept in memory per repo and revision; ``materialize`` writes a revision back to disk so the
upload can be reopened as a ``LeRobotDataset``. Any other request is recorded in ``unhandled`` and
answered 404, so a test can assert that nothing it did not expect was called.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

_REPO_ROUTE = re.compile(
    r"^/api/(?P<type>models|datasets|spaces)/(?P<repo>[^/]+/[^/]+)/(?P<op>[a-z-]+)/(?P<rev>.+)$"
)


@dataclass
class Repo:
    repo_type: str
    private: bool | None
    revisions: dict[str, dict[str, bytes]] = field(default_factory=lambda: {"main": {}})
    tags: dict[str, str] = field(default_factory=dict)  # tag -> revision
    commits: list[dict] = field(default_factory=list)


class HubState:
    def __init__(self) -> None:
        self.repos: dict[str, Repo] = {}
        self.requests: list[tuple[str, str]] = []
        self.unhandled: list[tuple[str, str]] = []
        self.lock = threading.Lock()

    def materialize(self, repo_id: str, dest: Path, revision: str = "main") -> Path:
        for path, data in self.repos[repo_id].revisions[revision].items():
            target = dest / path
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        return dest


def _make_handler(state: HubState):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args) -> None:  # keep test output clean; requests are in state
            pass

        def _body(self) -> bytes:
            n = int(self.headers.get("Content-Length") or 0)
            return self.rfile.read(n) if n else b""

        def _send(self, status: int, payload: dict | None = None, headers: dict | None = None) -> None:
            data = json.dumps(payload if payload is not None else {}).encode()
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)

        def _not_found(self, code: str, message: str) -> None:
            self._send(404, {"error": message}, {"X-Error-Code": code, "X-Error-Message": message})

        def _handle(self, method: str) -> None:
            path = urlsplit(self.path).path
            body = self._body()
            with state.lock:
                state.requests.append((method, path))
                if not self.headers.get("authorization", "").startswith("Bearer "):
                    self._send(401, {"error": "no token"})
                    return
                if method == "POST" and path == "/api/repos/create":
                    return self._create_repo(json.loads(body))
                if method == "POST" and path == "/api/validate-yaml":
                    return self._send(200, {"errors": [], "warnings": []})
                m = _REPO_ROUTE.match(path)
                if m:
                    repo_id, op, rev = m["repo"], m["op"], unquote(m["rev"])
                    repo = state.repos.get(repo_id)
                    if repo is None:
                        return self._not_found("RepoNotFound", f"Repository {repo_id} not found")
                    handler = {
                        ("POST", "preupload"): self._preupload,
                        ("POST", "commit"): self._commit,
                        ("POST", "branch"): self._branch,
                        ("POST", "tag"): self._create_tag,
                        ("DELETE", "tag"): self._delete_tag,
                    }.get((method, op))
                    if handler is not None:
                        return handler(repo_id, repo, rev, body)
                state.unhandled.append((method, path))
                self._not_found("EntryNotFound", f"{method} {path} is not served by the test hub")

        def _create_repo(self, payload: dict) -> None:
            repo_id = f"{payload.get('organization') or 'user'}/{payload['name']}"
            kind = payload.get("type") or "model"
            prefix = "" if kind == "model" else f"{kind}s/"
            url = f"http://{self.headers['Host']}/{prefix}{repo_id}"
            if repo_id in state.repos:
                return self._send(409, {"error": "You already created this repo", "url": url})
            state.repos[repo_id] = Repo(kind, payload.get("visibility") == "private")
            self._send(200, {"url": url, "name": repo_id})

        def _preupload(self, repo_id: str, repo: Repo, rev: str, body: bytes) -> None:
            files = json.loads(body)["files"]
            self._send(
                200,
                {
                    "files": [
                        {"path": f["path"], "uploadMode": "regular", "shouldIgnore": False} for f in files
                    ]
                },
            )

        def _commit(self, repo_id: str, repo: Repo, rev: str, body: bytes) -> None:
            if rev not in repo.revisions:
                return self._not_found("RevisionNotFound", f"Revision {rev} not found")
            lines = [json.loads(line) for line in body.decode().splitlines() if line.strip()]
            header = lines[0]
            if header.get("key") != "header":
                return self._send(400, {"error": "first NDJSON line must be the header"})
            files = repo.revisions[rev]
            for item in lines[1:]:
                value = item["value"]
                if item["key"] == "file":
                    if value.get("encoding") != "base64":
                        return self._send(400, {"error": "only base64 files are supported"})
                    files[value["path"]] = base64.b64decode(value["content"])
                elif item["key"] == "deletedFile":
                    files.pop(value["path"], None)
                else:
                    return self._send(400, {"error": f"unsupported commit operation {item['key']}"})
            oid = hashlib.sha1(body).hexdigest()
            repo.commits.append({"revision": rev, "summary": header["value"].get("summary"), "oid": oid})
            prefix = "" if repo.repo_type == "model" else f"{repo.repo_type}s/"
            url = f"http://{self.headers['Host']}/{prefix}{repo_id}/commit/{oid}"
            self._send(200, {"success": True, "commitOid": oid, "commitUrl": url})

        def _branch(self, repo_id: str, repo: Repo, branch: str, body: bytes) -> None:
            start = (json.loads(body) if body else {}).get("startingPoint") or "main"
            start = repo.tags.get(start, start)
            if start not in repo.revisions:
                return self._not_found("RevisionNotFound", f"Revision {start} not found")
            if branch in repo.revisions:
                return self._send(409, {"error": "branch exists"})
            repo.revisions[branch] = dict(repo.revisions[start])
            self._send(200, {})

        def _create_tag(self, repo_id: str, repo: Repo, rev: str, body: bytes) -> None:
            tag = json.loads(body)["tag"]
            if rev not in repo.revisions:
                return self._not_found("RevisionNotFound", f"Revision {rev} not found")
            if tag in repo.tags:
                return self._send(409, {"error": "tag exists"})
            repo.tags[tag] = rev
            self._send(200, {})

        def _delete_tag(self, repo_id: str, repo: Repo, tag: str, body: bytes) -> None:
            if tag not in repo.tags:
                return self._not_found("RevisionNotFound", f"Tag {tag} not found")
            del repo.tags[tag]
            self._send(200, {})

        def do_GET(self) -> None:
            self._handle("GET")

        def do_POST(self) -> None:
            self._handle("POST")

        def do_PUT(self) -> None:
            self._handle("PUT")

        def do_DELETE(self) -> None:
            self._handle("DELETE")

    return Handler


class LoopbackHub:
    """Context manager: ``with LoopbackHub() as hub: hub.url, hub.state``."""

    def __init__(self) -> None:
        self.state = HubState()
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), _make_handler(self.state))
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> LoopbackHub:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()
        self._thread.join(timeout=5)
