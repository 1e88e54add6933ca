# SPDX-License-Identifier: GPL-3.0-or-later
"""Fuzzing viscera.io.read_mesh and read_surface with atheris (libFuzzer): malformed files must be
refused in one line.

    python fuzz/fuzz_read_mesh.py fuzz/corpus/read_mesh -max_total_time=60 -timeout=10

An input is one byte that picks the file's extension (the digit "0" is .msh, "1" .vtu, "2" .mesh,
"3" .vtk, "4" .meshb, "5" .inp, read by read_mesh; "6" .obj, "7" .off, "8" .ply, "9" .stl, read by
read_surface; any other byte counts modulo 10), then the file's content.
read_mesh must return a mesh that validates (read_surface: finite points and triangles into
them), or raise one of its documented exceptions (exactly
ValueError, FileNotFoundError, IsADirectoryError or PermissionError, not a subclass such as
UnicodeDecodeError) with a one-line message that names the file, and print no numeric warning
(a RuntimeWarning is raised as an error). Anything else is a finding:
libFuzzer stops and writes the input to crash-<sha1> (a hang: timeout-<sha1>, -timeout seconds;
a memory blow-up: oom-<sha1>, -rss_limit_mb, 2048 MB by default). The seed corpus holds a tiny
valid file of each format and a few broken ones, named after what they are. libFuzzer's flags
pass through (-runs=N, -max_total_time=S, -timeout=S, -rss_limit_mb=M, ...); a finding replays
with ``python fuzz/fuzz_read_mesh.py crash-<sha1>``.

libFuzzer adds the inputs it finds interesting to the first folder it is given; when that is the
seed corpus, the harness puts a working folder (in the temporary folder, named on stderr) before
it, so that the seeds stay as they are. Give a folder of your own first to keep a corpus across runs.
"""

import os
import sys
import tempfile
import warnings

import atheris
import numpy  # noqa: F401  (imported first, so that only meshio and viscera are instrumented)

with atheris.instrument_imports():
    import meshio  # noqa: F401
    from viscera import surface_readers  # noqa: F401
    from viscera.io import read_mesh, read_surface

SEEDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "read_mesh")
EXTENSIONS = (".msh", ".vtu", ".mesh", ".vtk", ".meshb", ".inp", ".obj", ".off", ".ply", ".stl")
SURFACES = (".obj", ".off", ".ply", ".stl")
DOCUMENTED = (ValueError, FileNotFoundError, IsADirectoryError, PermissionError)

# the input goes to a file in a folder of its own
FOLDER = tempfile.mkdtemp(prefix="fuzz_read_mesh-")


def test_one_input(data: bytes) -> None:
    """Read data[1:] as a file with the extension data[0] picks; raise on anything undocumented."""
    if not data:
        return
    path = os.path.join(FOLDER, "input" + EXTENSIONS[(data[0] - ord("0")) % len(EXTENSIONS)])
    with open(path, "wb") as f:
        f.write(data[1:])
    try:
        if path.endswith(SURFACES):
            points, faces = read_surface(path)
            assert points.dtype == "float64" and points.shape[1:] == (3,) and faces.dtype == "int32"
            assert faces.shape[1:] == (3,) and len(faces) and faces.min() >= 0 and faces.max() < len(points)
            assert numpy.isfinite(points).all()
        else:
            read_mesh(path).validate()
    except DOCUMENTED as error:
        message = str(error)
        if type(error) not in DOCUMENTED:
            raise AssertionError(f"undocumented exception {type(error).__name__}: {message!r}") from error
        if len(message.splitlines()) != 1 or path not in message:
            raise AssertionError(f"the message is not one line naming the file: {message!r}") from error
    finally:
        os.remove(path)


def main() -> None:
    # libFuzzer adds the inputs it finds to the first folder it is given: never to the seeds
    argv = list(sys.argv)
    folders = [k for k, arg in enumerate(argv) if k and not arg.startswith("-")]
    if folders and os.path.abspath(argv[folders[0]]) == SEEDS:
        work = os.path.join(FOLDER, "corpus")
        os.mkdir(work)
        argv.insert(folders[0], work)
        print(f"fuzz_read_mesh: new inputs go to {work}", file=sys.stderr)
    # numpy's warnings (overflow, invalid values) would be printed to the user: findings too
    warnings.simplefilter("error", RuntimeWarning)
    atheris.Setup(argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
