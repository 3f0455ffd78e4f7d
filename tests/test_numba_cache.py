"""The numba cache refresh (:mod:`hybridmp._numba_cache`): a kernel module's edit empties the
package's cache, anything else leaves it."""

from __future__ import annotations

from hybridmp._numba_cache import STAMP, refresh


def test_the_cache_is_emptied_when_a_kernel_source_changes(tmp_path):
    kernels, other = tmp_path / "kernels.py", tmp_path / "plain.py"
    kernels.write_text("from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x\n")
    other.write_text("X = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    files = [cache / "kernels.f-3.py311.nbi", cache / "kernels.f-3.py311.1.nbc", cache / "plain.cpython-311.pyc"]
    for f in files:
        f.write_text("x")
    sources = [kernels, other]
    assert refresh(tmp_path, sources)  # no stamp yet: emptied and stamped
    assert not files[0].exists() and not files[1].exists() and files[2].exists() and (cache / STAMP).exists()
    files[0].write_text("x")
    assert not refresh(tmp_path, sources) and files[0].exists()  # unchanged: kept
    other.write_text("X = 2\n")  # no kernel in it
    assert not refresh(tmp_path, sources) and files[0].exists()
    kernels.write_text(kernels.read_text() + "# edited\n")
    assert refresh(tmp_path, sources) and not files[0].exists()
