"""Campaign data integrity under faults: changed specs, damaged chunks, kills, interrupts.

Every test compares with the uninterrupted table of the same spec: a campaign must never
lose or mix rows silently.
"""

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cpsmc.errors import CPSMCWarning
from cpsmc.studies.campaign import CampaignError, load_table, parse_spec, run_campaign
from cpsmc.studies.campaign.executors import Progress

SPEC = {
    "campaign": {
        "scenario": "paper",
        "runs": 6,
        "seed": 7,
        "chunk": 3,
        "controllers": ["PSMC", "#1"],
        "steps": 30,
    },
    "sweep": {"axes": {"controller.N": [9, 12]}},
}


def same_tables(a, b):
    assert set(a) == set(b)
    for key in a:
        if a[key].dtype.kind == "f":
            np.testing.assert_array_equal(a[key], b[key])
        else:
            assert np.array_equal(a[key], b[key]), key


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    run_campaign(parse_spec(SPEC), out, report=False)
    return load_table(out)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def changed(**edits):
    spec = copy.deepcopy(SPEC)
    for path, value in edits.items():
        table, key = path.split("__")
        spec[table][key] = value
    return spec


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (changed(campaign__chunk=2), r"chunk 3 -> 2"),
        (changed(campaign__seed=8), r"seed 7 -> 8"),
        (changed(campaign__runs=9), r"runs 6 -> 9"),
        (changed(sweep__axes={"controller.N": [9, 13]}), r"points \[\[9\], \[12\]\] -> \[\[9\], \[13\]\]"),
        (changed(campaign__steps=31), r"the base scenario's content \(digest"),
        (changed(campaign__controllers=["PSMC"]), r'controllers \["PSMC", "#1"\] -> \["PSMC"\]'),
    ],
)
def test_resume_with_another_spec_is_refused_and_writes_nothing(tmp_path, spec, message):
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC), out, stop_after=3)
    before = snapshot(out)
    with pytest.raises(
        CampaignError, match=rf"^resume: .* was made with another spec: .*{message}.*Nothing was written"
    ):
        run_campaign(parse_spec(spec), out, resume=True)
    assert snapshot(out) == before


def test_a_changed_base_scenario_file_is_refused(tmp_path):
    from cpsmc import paper_scenario_path

    scenario = tmp_path / "base.toml"
    scenario.write_text(paper_scenario_path().read_text())
    spec = changed(campaign__scenario="base.toml")
    run_campaign(parse_spec(spec, root=tmp_path), tmp_path / "c", stop_after=2)
    scenario.write_text(scenario.read_text().replace("eps = 0.5", "eps = 0.4"))
    with pytest.raises(CampaignError, match=r"the base scenario's content"):
        run_campaign(parse_spec(spec, root=tmp_path), tmp_path / "c", resume=True)


def test_the_spec_name_and_path_do_not_count(tmp_path, reference):
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC, source="first.toml"), out, stop_after=3)
    renamed = changed(campaign__name="renamed")
    run_campaign(parse_spec(renamed, source="elsewhere/second.toml"), out, resume=True, report=False)
    same_tables(reference, load_table(out))
    recorded = json.loads((out / "campaign.json").read_text())
    assert recorded["source"] == "second.toml"  # no path of the machine in the dataset
    assert recorded["fingerprint"]["seed"] == 7


def test_damaged_chunks_are_recomputed_on_resume(tmp_path, reference):
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC), out, report=False)
    files = sorted((out / "results").glob("*.parquet"))
    other = tmp_path / "other"
    run_campaign(parse_spec(changed(campaign__seed=8)), other, stop_after=1)
    foreign = other / "results" / files[0].name
    files[0].write_bytes(foreign.read_bytes())  # the same chunk of another seed
    files[1].write_bytes(files[1].read_bytes()[:100])  # cut by a kill
    files[2].write_bytes(b"")  # empty
    (out / "results" / (files[3].name + ".tmp")).write_bytes(b"partial")  # a write that never finished
    with pytest.warns(CPSMCWarning) as caught:
        run_campaign(parse_spec(SPEC), out, resume=True, report=False)
    text = " | ".join(str(w.message) for w in caught)
    assert f"{files[1].name} is unreadable" in text and f"{files[2].name} is unreadable" in text
    assert f"{files[0].name} was written for another spec" in text
    assert "recomputing it" in text
    assert not list((out / "results").glob("*.tmp"))
    same_tables(reference, load_table(out))


def test_a_cut_chunk_gives_a_clear_error_in_the_report(tmp_path):
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC), out, stop_after=2)
    first = sorted((out / "results").glob("*.parquet"))[0]
    first.write_bytes(first.read_bytes()[:50])
    with pytest.raises(
        CampaignError, match=rf"{first.name} is unreadable .* with resume=True to recompute it"
    ):
        load_table(str(out))  # a str path works too


@pytest.mark.slow
def test_every_bit_flip_of_a_chunk_is_caught_or_harmless(tmp_path):
    """400 single-bit flips over one chunk file: each either leaves the same table or is
    refused by the check (Parquet page checksums, the record, the content checksum);
    none crashes a resume or a report, and a resume recomputes the chunk."""
    from cpsmc.studies.campaign.data import read_chunk

    spec = parse_spec(SPEC)
    out = tmp_path / "c"
    run_campaign(spec, out, report=False)
    path = sorted((out / "results").glob("*.parquet"))[0]
    key = next(k for k in spec.chunks() if path.name.startswith(f"p{k[0]:03d}"))
    record = spec.chunk_record(key)
    original = path.read_bytes()
    good, problem = read_chunk(path, record)
    assert problem is None
    rng = np.random.default_rng(0)
    caught = 0
    for bit in rng.choice(len(original) * 8, size=400, replace=False):
        data = bytearray(original)
        data[bit // 8] ^= 1 << (bit % 8)
        path.write_bytes(bytes(data))
        table, problem = read_chunk(path, record)
        if problem is None:  # accepted: then it is the same table (a flip in padding or stats)
            assert table.schema.equals(good.schema), bit
            for name in good.column_names:  # NaN-aware: the metrics hold NaN
                np.testing.assert_array_equal(
                    table.column(name).to_numpy(zero_copy_only=False),
                    good.column(name).to_numpy(zero_copy_only=False),
                )
        else:
            caught += 1
            assert problem.split()[0] in ("is", "was", "does", "carries"), problem
    assert caught >= 200  # 247 at this seed: the rest fell in statistics and padding, harmless
    path.write_bytes(bytes(b ^ 0xFF if i == len(original) // 2 else b for i, b in enumerate(original)))
    with pytest.raises(CampaignError, match=rf"{path.name} (is|was|does)"):
        load_table(out)  # the report refuses, naming the file
    with pytest.warns(CPSMCWarning, match=rf"{path.name} .*recomputing it"):
        run_campaign(spec, out, resume=True, report=False)
    assert read_chunk(path, record)[1] is None


def test_chunks_of_another_base_scenario_or_point_are_refused(tmp_path):
    """A valid chunk of a spec with another base scenario, or of another point, passes no
    check; an extra file the spec does not name is refused by the report."""
    spec = parse_spec(SPEC)
    out = tmp_path / "c"
    run_campaign(spec, out, report=False)
    files = sorted((out / "results").glob("*.parquet"))
    points = sorted({f.name[:4] for f in files})
    if len(points) > 1:  # a chunk copied over the same chunk of another point
        same = [f for f in files if f.name[4:] == files[0].name[4:] and f.name[:4] != files[0].name[:4]][0]
        same.write_bytes(files[0].read_bytes())
        with pytest.raises(CampaignError, match=rf"{same.name} was written for another (point|chunk)"):
            load_table(out)
        with pytest.warns(CPSMCWarning, match=rf"{same.name} was written for another"):
            run_campaign(spec, out, resume=True, report=False)
    extra = out / "results" / "p000-PSMC-closed-form-9999.parquet"
    extra.write_bytes(files[0].read_bytes())
    with pytest.raises(CampaignError, match=rf"{extra.name} is not a chunk of this campaign"):
        load_table(out)
    extra.unlink()
    from cpsmc import paper_scenario_path

    base = tmp_path / "base.toml"  # the paper's example with another initial state
    text = paper_scenario_path().read_text()
    assert "x0 = [" in text
    base.write_text(text.replace("x0 = [", "x0 = [0.5 + ", 1).replace("0.5 + ", "", 0))
    base.write_text(text.replace("x0 = [", "x0 = [-", 1))
    other = tmp_path / "other"
    run_campaign(
        parse_spec(changed(campaign__scenario=str(base)), source=str(tmp_path / "s.toml")),
        other,
        stop_after=1,
    )
    foreign = sorted((other / "results").glob("*.parquet"))[0]
    (out / "results" / foreign.name).write_bytes(foreign.read_bytes())
    with pytest.raises(CampaignError, match=rf"{foreign.name} was written for another spec"):
        load_table(out)
    with pytest.warns(
        CPSMCWarning, match=rf"{foreign.name} was written for another spec: removed, recomputing it"
    ):
        run_campaign(spec, out, resume=True, report=False)


def test_rows_a_point_does_not_own_are_removed(tmp_path, reference):
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC), out, report=False)
    stray = out / "results" / "p099-PSMC-closed-form-0000.parquet"
    stray.write_bytes(sorted((out / "results").glob("*.parquet"))[0].read_bytes())
    with pytest.warns(CPSMCWarning, match="is not a chunk of this spec: removed"):
        run_campaign(parse_spec(SPEC), out, resume=True, report=False)
    assert not stray.exists()
    same_tables(reference, load_table(out))


@pytest.mark.slow
def test_dask_workers_need_no_output_folder(tmp_path, reference, monkeypatch):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()
    monkeypatch.chdir(first)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        monkeypatch.chdir(second)  # the workers started elsewhere: a relative --out is the client's
        out = run_campaign(parse_spec(SPEC), Path("rel"), dask=cluster.scheduler_address, report=False)
    assert out == second / "rel"
    assert not (first / "rel").exists()
    same_tables(reference, load_table(second / "rel"))


def test_unreachable_dask_fails_before_writing(tmp_path):
    import socket

    with socket.socket() as probe:  # a loopback port where nothing listens
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(
        CampaignError, match=rf"^dask tcp://127.0.0.1:{port}: no Dask scheduler answers there"
    ):
        run_campaign(parse_spec(SPEC), tmp_path / "c", dask=f"tcp://127.0.0.1:{port}")
    with pytest.raises(CampaignError, match=r"^dask 'somewhere' is not a scheduler address"):
        run_campaign(parse_spec(SPEC), tmp_path / "c", dask="somewhere")
    assert not (tmp_path / "c").exists()


def test_two_campaigns_never_write_one_folder(tmp_path):
    import fcntl

    out = tmp_path / "c"
    out.mkdir()
    with open(out / ".lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(CampaignError, match="another cpsmc campaign is writing into"):
            run_campaign(parse_spec(SPEC), out)


def test_progress_rate_counts_only_this_session(monkeypatch):
    import io

    import cpsmc.studies.campaign.executors as campaign

    clock = iter([100.0, 102.0])
    monkeypatch.setattr(campaign.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    progress = Progress(total=10, done=9, stream=stream)  # 9 chunks found on disk
    progress.step()  # one computed now, in 2 s
    assert "10/10 chunks, 0.50 chunks/s" in stream.getvalue()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (changed(sweep__axes={"controller.N": [12, 12]}), r"sweep axis 'controller.N' lists 12 twice"),
        (
            {
                "campaign": SPEC["campaign"],
                "sweep": {"mode": "points", "points": [{"mismatch": 0.1}, {"mismatch": 0.1}]},
            },
            r"\[sweep\] points\[1\] repeats points\[0\]",
        ),
        (
            changed(campaign__controllers="PSMC"),
            r"\[campaign\] controllers = 'PSMC' but must be a non-empty list of names",
        ),
        (changed(campaign__controllers=["PSMC", "PSMC"]), r"\[campaign\] controllers lists 'PSMC' twice"),
        (changed(campaign__backends="daqp"), r"\[campaign\] backends = 'daqp' but must be a non-empty list"),
    ],
)
def test_repeated_and_mistyped_lists_are_refused(spec, message, tmp_path):
    with pytest.raises(CampaignError, match=message):
        parse_spec(spec, source="s.toml", root=tmp_path)


def test_pole_design_runs_once_per_point(tmp_path, monkeypatch):
    import tomllib

    from cpsmc import paper_scenario_path
    from cpsmc.io import scenario as scenario_module

    data = tomllib.loads(paper_scenario_path().read_text())
    data["surface"] = {"poles": [0.5]}
    (tmp_path / "poles.toml").write_text(scenario_module.to_toml(data))
    calls = []
    design = scenario_module.design_surface
    monkeypatch.setattr(scenario_module, "design_surface", lambda *a: calls.append(a) or design(*a))
    spec = parse_spec(changed(campaign__scenario="poles.toml"), root=tmp_path)
    run_campaign(spec, tmp_path / "c", report=False)  # 8 chunks over 2 points
    assert len(calls) == 2


# ---- kills and interrupts of the real command ------------------------------------------

LONG = """[campaign]
scenario = "paper"
runs = 40
seed = 11
chunk = 1
steps = 60
controllers = ["PSMC", "#1"]
"""


@pytest.fixture
def campaigns():
    """The campaign processes a test starts, and their workers: killed at the end
    whatever happened, so that none outlives the test."""
    started = []
    yield started
    for process in started:
        pids = children(process.pid)
        if process.poll() is None:
            process.kill()
            process.communicate()
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def start(tmp_path, campaigns, *extra, ignore_sigint=False):
    spec = tmp_path / "long.toml"
    spec.write_text(LONG)
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "cpsmc", "campaign", str(spec), "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as under nohup or `cmd &` in a script: SIGINT ignored from the start
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None,
    )
    campaigns.append(process)
    deadline = time.monotonic() + 60
    while len(list((out / "results").glob("*.parquet"))) < 2:  # let some chunks finish
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"the campaign did not start: {process.communicate()}")
        time.sleep(0.05)
    return process, spec, out


def children(pid):
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def gone(pid):
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split(")")[-1].split()[0] == "Z"  # exited, awaiting its reaper
    except FileNotFoundError:
        return True


def wait_gone(pids, seconds=10.0):
    deadline = time.monotonic() + seconds
    while not all(gone(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if not gone(p)]


@pytest.fixture(scope="module")
def long_reference(tmp_path_factory):
    import sys as _sys

    if not _sys.platform.startswith("linux"):
        pytest.skip("the process checks read /proc")
    folder = tmp_path_factory.mktemp("long")
    (folder / "long.toml").write_text(LONG)
    from cpsmc.studies.campaign.spec import load_spec

    run_campaign(load_spec(folder / "long.toml"), folder / "out", report=False)
    return load_table(folder / "out")


@pytest.mark.parametrize(
    ("sig", "code", "ignore_sigint"),
    [(signal.SIGINT, 130, False), (signal.SIGTERM, 143, False), (signal.SIGTERM, 143, True)],
)
@pytest.mark.slow
def test_interrupt_stops_soon_keeps_chunks_and_resumes_exactly(
    tmp_path, long_reference, campaigns, sig, code, ignore_sigint
):
    process, spec, out = start(tmp_path, campaigns, "--workers", "2", ignore_sigint=ignore_sigint)
    workers = children(process.pid)
    assert len(workers) == 2
    sent = time.monotonic()
    process.send_signal(sig)
    _, err = process.communicate(timeout=30)
    elapsed = time.monotonic() - sent
    assert process.returncode == code
    lines = [line for line in err.splitlines() if line.startswith("cpsmc:")]
    assert len(lines) == 1 and "interrupted:" in lines[0] and f"--out {out} --resume" in lines[0]
    assert "Traceback" not in err
    assert not wait_gone(workers), "a pool worker outlived the campaign"
    assert elapsed < 20  # not the minutes the queued chunks would take (not a timing test)
    done = len(list((out / "results").glob("*.parquet")))
    assert 0 < done < 80  # of 80 chunks
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "cpsmc",
            "campaign",
            str(spec),
            "--out",
            str(out),
            "--resume",
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    same_tables(long_reference, load_table(out))


@pytest.mark.slow
def test_killed_parent_takes_its_workers_with_it(tmp_path, long_reference, campaigns):
    process, spec, out = start(tmp_path, campaigns, "--workers", "2")
    workers = children(process.pid)
    assert len(workers) == 2
    os.kill(process.pid, signal.SIGKILL)
    process.communicate(timeout=30)
    assert not wait_gone(workers), "pool workers survived a SIGKILL of their parent"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "cpsmc",
            "campaign",
            str(spec),
            "--out",
            str(out),
            "--resume",
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    same_tables(long_reference, load_table(out))


def test_a_report_needs_every_chunk_and_a_folder_in_a_chunks_place_is_recomputed(tmp_path, reference):
    """campaign report on a folder with a chunk deleted is refused (it rewrote summary.csv
    from fewer rows); a folder put where a chunk was is removed and the chunk recomputed
    on resume (it stopped the resume)."""
    out = tmp_path / "c"
    run_campaign(parse_spec(SPEC), out, report=False)
    files = sorted((out / "results").glob("*.parquet"))
    files[0].unlink()
    with pytest.raises(
        CampaignError, match=rf"lacks 1 of its {len(files)} chunks \(first: results/{files[0].name}\)"
    ):
        load_table(out)
    files[0].mkdir()  # a folder in the chunk's place
    (files[0] / "inside").write_text("x")
    with pytest.raises(CampaignError, match=rf"{files[0].name} is not a regular file"):
        load_table(out)
    with pytest.warns(CPSMCWarning, match=rf"{files[0].name} is not a regular file: removed, recomputing it"):
        run_campaign(parse_spec(SPEC), out, resume=True, report=False)
    same_tables(reference, load_table(out))
