"""Issue 15, "any folder in, honest results out": hostile inputs fail with one clear line naming the file,
line, frame or field, and nothing already written is lost (interrupted imports, damaged caches, memory
bombs). Every file here is generated in tmp_path."""

from __future__ import annotations

import fcntl
import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_data_amass import write_body_model

from conftest import make_synthetic_clip
from jlm_env.cli import main
from jlm_env.data.amass import BodyModel, import_amass
from jlm_env.data.asf_amc import read_amc, read_asf
from jlm_env.data.bvh import read_bvh
from jlm_env.data.dataset import (
    JOURNAL_NAME,
    DatasetIndex,
    ImportOptions,
    convert_file,
    import_folder,
    load_split,
)
from jlm_env.data.retarget import MAX_FRAMES, MotionImportError
from jlm_env.motion import DamagedClipError, MotionClip

# ----------------------------------------------------------------------------------- generated files

BVH_HEAD = """HIERARCHY
ROOT Base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
}
MOTION
Frames: {frames}
Frame Time: {frame_time}
"""
FRAME_TIME_LINE = 18  # the line of "Frame Time:" in BVH_HEAD


def bvh_text(frames: int = 30, frame_time: str = "0.01") -> str:
    rows = "".join(f"0 {1 + 0.01 * k:.3f} 0 {k % 90} {k % 45} 0 {k % 60} 0 0\n" for k in range(frames))
    return BVH_HEAD.replace("{frames}", str(frames)).replace("{frame_time}", frame_time) + rows


@pytest.fixture
def joint_map(tmp_path: Path) -> Path:
    """A joint map for the generated two-bone skeleton (no CMU names in it)."""
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"Pelvis": "Base", "Spine1": "Arm", "Spine2": "Arm_End", "scale": 0.5}))
    return path


def bvh_folder(folder: Path, count: int, frames: int = 30) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    text = bvh_text(frames)
    for i in range(count):
        (folder / f"c{i:03d}.bvh").write_text(text)
    return folder


ASF = """:version 1.10
:name tiny
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lowerback
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
     dof rx ry rz
  end
  begin
     id 2
     name upperback
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
     dof rx ry rz
  end
  begin
     id 3
     name thorax
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
     dof rx ry rz
  end
:hierarchy
  begin
    root lowerback
    lowerback upperback
    upperback thorax
  end
"""
HIERARCHY_END = ASF.count("\n")  # the line of the final "end"


def amc_text(frames: int = 3) -> str:
    return ":FULLY-SPECIFIED\n:DEGREES\n" + "".join(
        f"{k}\nroot 0 {k} 0 {k} 0 0\nlowerback {k} 0 0\nupperback 0 {k} 0\nthorax 0 0 {k}\n"
        for k in range(1, frames + 1)
    )


def amass_file(path: Path, frames: int = 40, fps: float = 120.0, **extra: np.ndarray) -> Path:
    rng = np.random.default_rng(0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        poses=rng.normal(0, 0.2, (frames, 156)),
        trans=rng.normal(0, 0.1, (frames, 3)),
        betas=np.zeros(16),
        gender=np.array("female"),
        mocap_framerate=np.array(fps),
        **extra,
    )
    return path


def add_declared_member(path: Path, key: str, shape: tuple[int, ...], data: bytes = b"") -> None:
    """Append a member to an .npz whose .npy header declares ``shape`` (float64) but holds only ``data``:
    reading it would have numpy allocate the whole declared size."""
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{key}.npy", head.getvalue() + data)


# ------------------------------------------------------------------- 1. options refused, not ignored


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--scale", "-1", "argument --scale: must be a positive number, got '-1'"),
        ("--scale", "0", "argument --scale: must be a positive number, got '0'"),
        ("--scale", "nan", "argument --scale: must be a positive number, got 'nan'"),
        ("--scale", "inf", "argument --scale: must be a positive number, got 'inf'"),
        ("--fps", "0", "argument --fps: must be a positive number, got '0'"),
        ("--fps", "1e9", "argument --fps: must be 1 to 1000 frames per second, got '1e9'"),
        ("--amc-fps", "nan", "argument --amc-fps: must be a positive number, got 'nan'"),
        ("--workers", "0", "argument --workers: must be at least 1, got '0'"),
        ("--min-frames", "1.5", "argument --min-frames: expected a whole number, got '1.5'"),
    ],
)
def test_data_import_refuses_bad_numbers(
    tmp_path: Path, capsys, option: str, value: str, message: str
) -> None:
    src = bvh_folder(tmp_path / "src", 1)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["data", "import", str(src), "--out", str(out), "--no-progress", f"{option}={value}"])
    assert info.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"scale": -1.0}, r"scale must be a positive number of metres per unit \(or None\), got -1.0"),
        ({"scale": float("nan")}, r"scale must be a positive number"),
        ({"fps": float("inf")}, r"fps must be a number of frames per second in 1..1000, got inf"),
        ({"amc_fps": 0.001}, r"amc_fps must be a number of frames per second in 1..1000, got 0.001"),
        ({"gender": "robot"}, r"gender must be one of"),
        ({"paper_mode": "no"}, r"paper_mode must be True or False, got 'no'"),
    ],
)
def test_import_options_refuse_bad_values(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ImportOptions(**fields)


@pytest.mark.parametrize("scale", ["Infinity", "NaN", "true", "-0.5", "0"])
def test_joint_map_scale_must_be_a_positive_number(tmp_path: Path, scale: str) -> None:
    path = tmp_path / "map.json"
    path.write_text(f'{{"Pelvis": "Base", "scale": {scale}}}')
    src = tmp_path / "t.bvh"
    src.write_text(bvh_text())
    with pytest.raises(MotionImportError, match=rf"^{path}: key 'scale' must be a positive number"):
        convert_file(src, ImportOptions(joint_map=str(path)))


@pytest.mark.parametrize(
    "frame_time, message",
    [
        ("1000", r"Frame Time 1000 s is 0.001 fps, outside 1 to 1000 fps"),
        ("1e-9", r"Frame Time 1e-9 s is 1e\+09 fps, outside 1 to 1000 fps"),
        ("0", r"Frame Time must be a positive number of seconds, got '0'"),
        ("-0.01", r"Frame Time must be a positive number of seconds, got '-0.01'"),
        ("nan", r"Frame Time must be a positive number of seconds, got 'nan'"),
    ],
)
def test_bvh_frame_time_out_of_range_names_file_line_and_value(
    tmp_path: Path, joint_map: Path, frame_time: str, message: str
) -> None:
    path = tmp_path / "t.bvh"
    path.write_text(bvh_text(30, frame_time))
    with pytest.raises(MotionImportError, match=rf"^{path}: line {FRAME_TIME_LINE}: {message}"):
        read_bvh(path)
    with pytest.raises(MotionImportError, match=message):  # the import says the same, not "got 0.0"
        convert_file(path, ImportOptions(joint_map=str(joint_map)))


# ------------------------------------------------------------------------------ 2. byte-order marks


@pytest.mark.parametrize(
    "encode",
    [
        lambda t: b"\xef\xbb\xbf" + t.encode(),  # UTF-8 BOM (Windows editors)
        lambda t: t.encode("utf-16"),  # UTF-16 with its BOM
        lambda t: b"\xef\xbb\xbf" + t.replace("\n", "\r\n").encode(),  # BOM and CRLF
    ],
)
def test_byte_order_marks_are_accepted(tmp_path: Path, encode) -> None:
    plain_bvh, plain_asf, plain_amc = tmp_path / "p.bvh", tmp_path / "p.asf", tmp_path / "p.amc"
    plain_bvh.write_text(bvh_text())
    plain_asf.write_text(ASF)
    plain_amc.write_text(amc_text())
    bvh, asf, amc = tmp_path / "b.bvh", tmp_path / "b.asf", tmp_path / "b.amc"
    bvh.write_bytes(encode(bvh_text()))
    asf.write_bytes(encode(ASF))
    amc.write_bytes(encode(amc_text()))
    a, b = read_bvh(plain_bvh), read_bvh(bvh)
    assert b.names == a.names and b.fps == 100.0
    np.testing.assert_array_equal(a.local_rotations, b.local_rotations)
    skel = read_asf(asf)
    assert skel.name == "tiny" and skel.order() == read_asf(plain_asf).order()
    motion = read_amc(amc, skel)
    np.testing.assert_array_equal(motion.values["thorax"], read_amc(plain_amc, skel).values["thorax"])


# --------------------------------------------------------------------------- 3. ASF hierarchy cycles


@pytest.mark.parametrize(
    "line, message",
    [
        ("upperback thorax lowerback", r"makes a cycle: lowerback -> upperback -> lowerback"),
        ("thorax thorax", r"makes a cycle: thorax -> thorax"),
        ("thorax root", r"makes 'root' a child of 'thorax'"),
        (
            "root thorax",
            r"bone 'thorax' already has parent 'upperback' \(line \d+\); this line gives it a second",
        ),
        (
            "upperback thorax",
            r"bone 'thorax' already has parent 'upperback' \(line \d+\); this line lists it twice",
        ),
        ("thorax neck", r"hierarchy names unknown bone 'neck'"),
    ],
)
def test_asf_hierarchy_that_is_not_a_tree_is_refused_with_the_bones(
    tmp_path: Path, line: str, message: str
) -> None:
    path = tmp_path / "bad.asf"
    lines = ASF.splitlines()
    lines.insert(HIERARCHY_END - 1, f"    {line}")
    path.write_text("\n".join(lines) + "\n")
    t0 = time.monotonic()
    with pytest.raises(MotionImportError, match=rf"^{path}: line {HIERARCHY_END}: .*{message}"):
        read_asf(path)
    assert time.monotonic() - t0 < 5  # was: an endless loop, memory growing


@pytest.fixture
def alarm():
    """Fail (instead of hanging the test run) when a block takes more than the given seconds."""

    def on_alarm(*_):
        raise TimeoutError("timed out: the import hangs")

    old = signal.signal(signal.SIGALRM, on_alarm)
    yield signal.alarm
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def test_cyclic_asf_fails_its_files_and_the_pool_import_finishes(
    tmp_path: Path, joint_map: Path, alarm
) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "07.asf").write_text(ASF.replace("    upperback thorax\n", "    upperback thorax lowerback\n"))
    for n in ("07_01", "07_02"):
        (src / f"{n}.amc").write_text(amc_text())
    alarm(60)
    report = import_folder(src, tmp_path / "out", workers=2, progress=False, joint_map=str(joint_map))
    assert sorted(report.failed) == [str(src / "07_01.amc"), str(src / "07_02.amc")]
    assert all("makes a cycle: lowerback -> upperback -> lowerback" in m for m in report.failed.values())


# ------------------------------------------------------------------------------ 4. interrupted import


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc: no psutil)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _running(pid: int) -> bool:
    """Alive and not a zombie (a killed orphan may stay a zombie where nothing reaps it)."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _import_command(src: Path, out: Path, joint_map: Path, workers: int = 2) -> list[str]:
    return [
        sys.executable,
        "-c",
        "import sys; from jlm_env.cli import main; sys.exit(main(sys.argv[1:]))",
        "data",
        "import",
        str(src),
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
        "--joint-map",
        str(joint_map),
    ]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_interrupted_import_keeps_finished_clips_and_leaves_no_workers(
    tmp_path: Path, joint_map: Path, sig: int
) -> None:
    src = bvh_folder(tmp_path / "src", 30, frames=1200)
    out = tmp_path / "out"
    cmd = _import_command(src, out, joint_map)
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("*.npz"))) < 3:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the import did not start"
            time.sleep(0.02)
        workers = _children(proc.pid)
        assert len(workers) >= 2
        t0 = time.monotonic()
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # Ctrl-C in a terminal reaches the whole process group
        else:
            os.kill(proc.pid, sig)  # the parent alone
        _, err = proc.communicate(timeout=30)  # (would block while orphaned workers hold the pipes)
        took = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [w for w in workers if _running(w)], "pool workers outlived the import"
    finally:
        for pid in [proc.pid, *workers]:
            if _running(pid):
                os.kill(pid, signal.SIGKILL)
    done = {p.stem for p in out.glob("*.npz")}
    indexed = set(DatasetIndex.load(out).clips)
    assert indexed <= done and len(done - indexed) <= 2  # at most the results in flight are redone
    assert len(done) < 30  # it was interrupted, not finished
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and took < 10  # was: 5-15 s of converting on, then no index
        assert err.strip().splitlines()[-1].startswith("interrupted: the clips finished so far are kept")
        assert set(json.loads((out / "index.json").read_text())["clips"]) == indexed
        assert not (out / JOURNAL_NAME).exists()  # folded into index.json
    else:
        assert proc.returncode == -signal.SIGKILL
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert again.stdout.splitlines()[0] == (
        f"{out}: {30 - len(indexed)} imported, {len(indexed)} already done, 0 too short (skipped), 0 failed"
    )
    assert not list(out.glob(".*.tmp")) and not (out / JOURNAL_NAME).exists()
    assert len(DatasetIndex.load(out).clips) == 30


def test_temporaries_of_a_killed_writer_are_removed_by_the_next_import(
    tmp_path: Path, joint_map: Path
) -> None:
    src = bvh_folder(tmp_path / "src", 2)
    out = tmp_path / "out"
    out.mkdir()
    # A real single-process writer killed mid-write (SIGKILL: no cleanup of its own).
    code = (
        "import os, signal, sys; from jlm_env.io_utils import atomic_write; "
        "atomic_write(sys.argv[1], lambda f: (f.write(b'PK half a clip'), f.flush(), "
        "os.kill(os.getpid(), signal.SIGKILL)))"
    )
    killed = subprocess.run([sys.executable, "-c", code, str(out / "c000.npz")], timeout=60)
    assert killed.returncode == -signal.SIGKILL
    (stale,) = out.glob(".c000.npz.*.tmp")
    index_tmp = out / ".index.json.abcd1234.tmp"
    index_tmp.write_text("{")
    fresh = out / ".c001.npz.zzzz9999.tmp"  # modified after the run started (a live writer's): kept
    fresh.write_text("x")
    os.utime(fresh, (time.time() + 3600, time.time() + 3600))
    others = [out / ".notes.tmp", out / "c001.tmp", out / ".c001.npz.tmp", out / "mine.npz.abcd1234.tmp"]
    for p in others:
        p.write_text("not ours")
    old = time.time() - 60
    for p in (stale, index_tmp):
        os.utime(p, (old, old))

    # While another import of the folder runs (it holds the import lock), nothing is removed.
    with open(out / ".import.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_SH)
        import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
        assert stale.exists() and index_tmp.exists()
    report = import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
    assert sorted(report.skipped) == ["c000", "c001"]
    assert not stale.exists() and not index_tmp.exists()
    assert fresh.exists() and all(p.exists() for p in others)
    assert MotionClip.load(out / "c000.npz").num_frames > 2  # the killed write left no half clip behind


def test_journal_survives_without_index_and_skips_a_cut_line(tmp_path: Path, joint_map: Path) -> None:
    src = bvh_folder(tmp_path / "src", 3)
    out = tmp_path / "out"
    import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
    index = DatasetIndex.load(out)
    # As a kill leaves it: entries in the journal only, the last line cut short, no index.json.
    lines = [json.dumps({"options": index.options, "id": c, "entry": e}) for c, e in index.clips.items()]
    (out / JOURNAL_NAME).write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
    (out / "index.json").unlink()
    assert sorted(DatasetIndex.load(out).clips) == ["c000", "c001"]
    report = import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
    assert report.imported == ["c002"] and sorted(report.skipped) == ["c000", "c001"]
    assert not (out / JOURNAL_NAME).exists() and len(DatasetIndex.load(out).clips) == 3


# ---------------------------------------------------------------------------------- 5. damaged cache


@pytest.mark.parametrize(
    "damage",
    [
        lambda b: b[: len(b) // 2],  # truncated (disk full, killed copy)
        lambda b: b"",  # empty
        lambda b: b[:100] + bytes(x ^ 0xFF for x in b[100:400]) + b[400:],  # corrupted member data
        lambda b: b"\x93NUMPY not a clip at all",
        lambda b: os.urandom(len(b)),
    ],
    ids=["truncated", "empty", "corrupted", "npy-like", "random"],
)
def test_damaged_clip_file_names_the_file(tmp_path: Path, damage) -> None:
    path = make_synthetic_clip(30).save(tmp_path / "clip.npz")
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(DamagedClipError, match=rf"^{path}: "):
        MotionClip.load(path)


def test_damaged_clip_file_missing_key_and_missing_file(tmp_path: Path) -> None:
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(DamagedClipError, match=r"other.npz: not a MotionClip file \(missing key"):
        MotionClip.load(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        MotionClip.load(tmp_path / "none.npz")


def test_reimport_converts_a_truncated_output_clip_again(tmp_path: Path, joint_map: Path) -> None:
    src = bvh_folder(tmp_path / "src", 2)
    out = tmp_path / "out"
    import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
    (out / "c001.npz").write_bytes((out / "c001.npz").read_bytes()[:300])
    with pytest.warns(
        UserWarning, match=rf"{out / 'c001.npz'}: damaged clip file .*converting .*c001.bvh again"
    ):
        report = import_folder(src, out, workers=1, progress=False, joint_map=str(joint_map))
    assert report.imported == ["c001"] and report.skipped == ["c000"]
    MotionClip.load(out / "c001.npz")


@pytest.mark.filterwarnings("ignore:.*no body model")
def test_load_split_rebuilds_a_damaged_cached_clip(tmp_path: Path) -> None:
    root = tmp_path / "amass"
    for n in ("01", "02"):
        amass_file(root / "MPI_HDM05" / "bk" / f"HDM_bk_{n}_poses.npz")
    cache = tmp_path / "cache"
    first = load_split("amass-p2-hdm05", "test", data_dir=root, cache=cache, progress=False, workers=1)
    assert len(first) == 2
    damaged = cache / f"{first[1].clip_id}.npz"
    data = bytearray(damaged.read_bytes())
    data[200:600] = bytes(b ^ 0xFF for b in data[200:600])  # inside a member: still looks like a zip
    damaged.write_bytes(bytes(data))
    untouched = (cache / f"{first[0].clip_id}.npz").stat().st_mtime_ns
    with pytest.warns(UserWarning, match=rf"{damaged}: damaged clip file .*: rebuilding it from .*HDM_bk_02"):
        again = load_split("amass-p2-hdm05", "test", data_dir=root, cache=cache, progress=False, workers=1)
    assert [c.clip_id for c in again] == [c.clip_id for c in first]
    np.testing.assert_array_equal(again[1].local_rotations, first[1].local_rotations)
    assert (cache / f"{first[0].clip_id}.npz").stat().st_mtime_ns == untouched  # only that one redone
    MotionClip.load(damaged)  # whole again


# ---------------------------------------------------------------------------------- 6. memory bombs


@pytest.mark.parametrize("fps", [0.001, 0.5, 5000.0, float("nan")])
def test_amass_frame_rate_out_of_range_is_refused(tmp_path: Path, fps: float) -> None:
    path = amass_file(tmp_path / "slow_poses.npz", fps=fps)
    t0 = time.monotonic()
    with pytest.raises(
        MotionImportError, match=rf"^{path}: key 'mocap_framerate' must be a positive frame rate"
    ):
        convert_file(path)
    assert time.monotonic() - t0 < 5  # was: 9.4 GiB asked for by the resampling


@pytest.mark.filterwarnings("ignore:.*no body model")
def test_unused_npz_member_is_never_decompressed(tmp_path: Path) -> None:
    path = amass_file(tmp_path / "run_poses.npz")
    add_declared_member(path, "dmpls", (2**40,))  # 8 TiB declared: reading it could not even allocate
    clip = import_amass(path)
    assert clip.num_frames == 40


@pytest.mark.parametrize(
    "key, shape",
    [("poses", (MAX_FRAMES + 1, 156)), ("trans", (MAX_FRAMES + 1, 3)), ("betas", (10**6,))],
)
def test_oversized_needed_member_is_refused_before_reading(tmp_path: Path, key: str, shape: tuple) -> None:
    path = tmp_path / "big_poses.npz"
    data = {"poses": np.zeros((40, 156)), "trans": np.zeros((40, 3)), "betas": np.zeros(16)}
    data.pop(key)
    np.savez(path, gender=np.array("male"), mocap_framerate=np.array(60.0), **data)
    add_declared_member(path, key, shape)
    with pytest.raises(
        MotionImportError, match=rf"^{path}: key '{key}' declares shape .* refused before reading"
    ):
        import_amass(path)


def test_body_model_reads_only_its_four_keys(tmp_path: Path) -> None:
    path = write_body_model(tmp_path / "model.npz", seed=0)
    add_declared_member(path, "posedirs", (2**40,))
    assert BodyModel.load(path).v_template.shape[1] == 3


def test_resampled_frame_count_is_bounded(tmp_path: Path, joint_map: Path, monkeypatch) -> None:
    import jlm_env.data.resample as resample

    monkeypatch.setattr(resample, "MAX_FRAMES", 1000)  # (the real bound, 2 million, in small)
    path = tmp_path / "slow.bvh"
    path.write_text(bvh_text(30, "1"))  # 1 fps, in range: 30 frames become 1741 at 60 fps
    with pytest.raises(
        MotionImportError, match=rf"^{path}: resampling 30 frames at 1 fps to 60 fps would give 1741"
    ):
        convert_file(path, ImportOptions(joint_map=str(joint_map)))
