"""`rig remote URL submit|jobs|show|follow|cancel|estop|confirm ...`: the service's client.

The token comes from RIG_TOKEN or --token-file (never from the command line: it would show in `ps`).
`submit ... --wait` follows the job to its end and exits with its code (0 done, 1 a trip or a failed
case, 2 refused, 3 an internal error), as the command itself would; `--junit FILE` saves a plan's JUnit.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:   # imported where used: every `rig` command builds this parser
    import httpx

EXIT_BY_STATE = {"succeeded": 0, "failed": 1, "cancelled": 1, "error": 3, "interrupted": 3, "expired": 2}
FINAL = tuple(EXIT_BY_STATE)


class RemoteError(Exception):
    """The service refused or could not be reached (one line)."""


def add_command(sub) -> None:
    p = sub.add_parser("remote", help="talk to a rig serve: submit jobs, list and follow them, cancel, e-stop",
                       description="Token from RIG_TOKEN or --token-file.")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an internal error")
    p.add_argument("url", help="the service, e.g. http://rig-pc:8750 (or unix:/path/to/socket)")
    p.add_argument("--token-file", metavar="FILE", help="read the token from FILE instead of RIG_TOKEN")
    verbs = p.add_subparsers(dest="verb", required=True)

    submit = verbs.add_parser("submit", help="submit a job: run | simulate | test PLAN | commission STEP")
    submit.add_argument("kind", choices=("run", "simulate", "test", "commission"))
    submit.add_argument("what", nargs="?", help="test: the plan file; commission: the step (or all)")
    submit.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    submit.add_argument("--duration", type=float, metavar="S", help="run: as rig run --duration")
    submit.add_argument("--no-approach", action="store_true", help="run: as rig run --no-approach")
    submit.add_argument("--target", choices=("rig", "emulator", "sim"), default="sim", help="test: where the cases run")
    submit.add_argument("--only", action="append", default=[], metavar="GLOB", help="test: only cases matching")
    submit.add_argument("--sim", action="store_true", help="commission: the in-process model")
    submit.add_argument("--priority", type=int, default=0)
    submit.add_argument("--queue-timeout", type=float, metavar="S")
    submit.add_argument("--max-duration", type=float, metavar="S")
    submit.add_argument("--wait", action="store_true", help="follow the job to its end; exit with its code")
    submit.add_argument("--junit", metavar="FILE", help="with --wait: save the plan's JUnit here")

    listing = verbs.add_parser("jobs", help="the history, newest first")
    listing.add_argument("--state")
    listing.add_argument("--kind")
    listing.add_argument("--limit", type=int, default=20)
    for name, text in (("show", "one job as JSON"), ("follow", "a job's live stream until it ends"),
                       ("cancel", "cancel a job (running: its e-stop path)")):
        verbs.add_parser(name, help=text).add_argument("job", type=int)
    verbs.add_parser("estop", help="e-stop whatever runs on the rig, now")
    confirm = verbs.add_parser("confirm", help="answer a commissioning job's question")
    confirm.add_argument("job", type=int)
    confirm.add_argument("--no", action="store_true", help="answer no (the job is cancelled, valve safe)")
    p.set_defaults(handler=remote_command)


def remote_command(args: argparse.Namespace) -> int:
    from rig.config import ConfigError

    try:
        with _client(args) as client:
            return _VERBS[args.verb](client, args)
    except RemoteError as exc:
        raise ConfigError(str(exc)) from None


def _client(args: argparse.Namespace) -> httpx.Client:
    import httpx

    token = _token(args.token_file)
    url, transport = args.url, None
    if url.startswith("unix:"):
        transport, url = httpx.HTTPTransport(uds=url.removeprefix("unix:")), "http://rig"
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60.0,
                        transport=transport)


def _token(token_file: str | None) -> str:
    if token_file:
        try:
            return Path(token_file).read_text().strip()
        except OSError as exc:
            raise RemoteError(f"--token-file {token_file}: {exc.strerror}") from None
    token = os.environ.get("RIG_TOKEN", "").strip()
    if not token:
        raise RemoteError("no token: set RIG_TOKEN or give --token-file (rig serve token add NAME --role ...)")
    return token


def _call(client: httpx.Client, method: str, path: str, **kwargs: Any) -> Any:
    import httpx

    try:
        answer = client.request(method, path, **kwargs)
    except httpx.HTTPError as exc:
        raise RemoteError(f"{client.base_url}: {exc}") from None
    if answer.status_code >= 400:
        try:
            detail = answer.json().get("detail", answer.text)
        except ValueError:
            detail = answer.text
        raise RemoteError(f"{method} {path}: {answer.status_code} {detail}")
    return answer.json()


def _submit(client: httpx.Client, args: argparse.Namespace) -> int:
    body: dict[str, Any] = {"kind": args.kind, "set": args.overrides, "priority": args.priority}
    if args.queue_timeout is not None:
        body["queue_timeout_s"] = args.queue_timeout
    if args.max_duration is not None:
        body["max_duration_s"] = args.max_duration
    if args.kind == "run":
        body.update(duration_s=args.duration, no_approach=args.no_approach)
    elif args.kind == "test":
        if not args.what:
            raise RemoteError("submit test: name the plan file, e.g. plans/paper.yaml")
        body.update(_plan(Path(args.what)), target=args.target, only=args.only)
    elif args.kind == "commission":
        if not args.what:
            raise RemoteError("submit commission: name the step (bus, sensors, valve, stroke, friction, tune or all)")
        body.update(step=args.what, sim=args.sim)
    job = _call(client, "POST", "/api/jobs", json=body)
    print(f"job {job['id']} ({job['kind']}) {job['state']}", file=sys.stderr)
    if not args.wait:
        print(job["id"])
        return 0
    final = _follow_job(client, job["id"])
    if args.junit:
        _save(client, final, "junit.xml", Path(args.junit))
    return _exit_code(final)


def _plan(path: Path) -> dict[str, Any]:
    """The plan's text, its config path made relative to here (the service reads it in its working directory)."""
    import yaml

    from rig.config import StrictLoader

    try:
        text = path.read_text()
        data = yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except OSError as exc:
        raise RemoteError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError:
        raise RemoteError(f"{path}: is not valid YAML") from None
    if isinstance(data, dict) and isinstance(data.get("config"), str) and not Path(data["config"]).is_absolute():
        data["config"] = os.path.relpath(path.parent / data["config"])
        text = yaml.safe_dump(data, sort_keys=False)
    return {"plan_yaml": text, "plan_name": str(path)}


def _save(client: httpx.Client, job: dict[str, Any], name: str, target: Path) -> None:
    import httpx

    if not any(a["name"] == name for a in job.get("artifacts", [])):
        print(f"rig remote: job {job['id']} has no {name}", file=sys.stderr)
        return
    try:
        answer = client.get(f"/api/jobs/{job['id']}/artifacts/{name}")
        answer.raise_for_status()
    except httpx.HTTPError as exc:
        raise RemoteError(f"{name}: {exc}") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(answer.content)
    print(f"wrote {target}", file=sys.stderr)


def _exit_code(job: dict[str, Any]) -> int:
    if job["state"] in ("succeeded", "failed", "error") and job.get("exit_code") is not None:
        return int(job["exit_code"])
    return EXIT_BY_STATE.get(job["state"], 3)


def _follow_job(client: httpx.Client, job_id: int) -> dict[str, Any]:
    """Print the job's states and events as they come (one line each, a figure line a second); its final record."""
    import httpx

    last_line = 0.0
    while True:
        try:
            with client.stream("GET", f"/api/jobs/{job_id}/live", timeout=httpx.Timeout(60.0, read=None)) as stream:
                if stream.status_code >= 400:
                    stream.read()
                    raise RemoteError(f"follow {job_id}: {stream.status_code} {stream.text}")
                for line in stream.iter_lines():
                    if not line.startswith("data: "):
                        continue
                    message = json.loads(line[6:])
                    if message["type"] == "state":
                        extra = message.get("question") or message.get("reason") or ""
                        print(f"job {job_id}: {message['state']}" + (f": {extra}" if extra else ""), file=sys.stderr)
                    elif message["type"] == "event":
                        print(f"job {job_id}: [{message.get('t_s') or 0:8.3f} s] {message['level']}: "
                              f"{message['message']}", file=sys.stderr)
                    elif message["type"] == "cycles" and message["samples"]:
                        t, _, position, error = message["samples"][-1][:4]
                        if t is not None and t - last_line >= 1.0:
                            last_line = t
                            print(f"job {job_id}: t {t:7.2f} s  x {position or 0:+.4f} m  e {(error or 0) * 1e3:+7.2f} mm",
                                  file=sys.stderr)
        except httpx.HTTPError as exc:
            print(f"rig remote: live stream lost ({exc}); asking again", file=sys.stderr)
        job = _call(client, "GET", f"/api/jobs/{job_id}")
        if job["state"] in FINAL:
            return job


def _jobs(client: httpx.Client, args: argparse.Namespace) -> int:
    params = {k: v for k, v in (("state", args.state), ("kind", args.kind), ("limit", args.limit)) if v}
    for job in _call(client, "GET", "/api/jobs", params=params)["jobs"]:
        figure = (job.get("summary") or {}).get("max_abs_error_m")
        shown = f"max|e| {figure * 1e3:.2f} mm" if isinstance(figure, (int, float)) else ""
        print(f"{job['id']:>6}  {job['kind']:<10} {job['state']:<22} {job['owner']:<16} {job['submitted_at'][:19]}  "
              f"{shown}")
    return 0


def _show(client: httpx.Client, args: argparse.Namespace) -> int:
    print(json.dumps(_call(client, "GET", f"/api/jobs/{args.job}"), indent=2))
    return 0


def _follow(client: httpx.Client, args: argparse.Namespace) -> int:
    return _exit_code(_follow_job(client, args.job))


def _cancel(client: httpx.Client, args: argparse.Namespace) -> int:
    answer = _call(client, "POST", f"/api/jobs/{args.job}/cancel")
    print(f"job {args.job}: {answer['state']}, valve safe: {answer['safe']}", file=sys.stderr)
    return 0


def _estop(client: httpx.Client, args: argparse.Namespace) -> int:
    answer = _call(client, "POST", "/api/rig/estop")
    print(f"e-stop: jobs {answer['stopped'] or 'none running'}, valve safe: {answer['safe']}", file=sys.stderr)
    return 0


def _confirm(client: httpx.Client, args: argparse.Namespace) -> int:
    answer = _call(client, "POST", f"/api/jobs/{args.job}/confirm", json={"answer": "no" if args.no else "yes"})
    print(f"job {args.job}: answered {answer['answer']} to: {answer['question']}", file=sys.stderr)
    return 0


_VERBS = {"submit": _submit, "jobs": _jobs, "show": _show, "follow": _follow, "cancel": _cancel, "estop": _estop,
          "confirm": _confirm}
