"""The ``load`` stage and scan I/O: the one place that reads and writes scan files.

Every other module works on :class:`stages.types.Scan` objects; the file I/O of plyfile, trimesh, open3d, laspy and
pye57 stays here so that their traps are handled once. One module per format family:

* :mod:`.read` -- ``read_scan``, the entry point, dispatching on the extension;
* :mod:`.ply` -- PLY through plyfile (header checked before the data, binary elements memory-mapped, no open3d
  import), with the checks plyfile lacks; the PLY writer;
* :mod:`.las` -- LAS / LAZ through laspy, georeferenced records kept exact;
* :mod:`.e57` -- E57 through pye57;
* :mod:`.meshes` -- OBJ read through trimesh, STL and OFF through open3d; the mesh writer (PLY by plyfile, GLB and
  OBJ by trimesh, STL by open3d);
* :mod:`.open3d_io` -- open3d itself (lazy, silenced) and the clouds it reads (PCD, XYZ, PTS);
* :mod:`.atomic` -- every write goes to a temporary name, is fsynced and renamed;
* :mod:`.errors` -- :class:`ScanReadError` / :class:`ScanWriteError`, one line ``"{path}: {cause}"``;
* :mod:`.stage` -- the ``load`` stage.
"""

from .atomic import atomic_path, atomic_write
from .errors import ScanReadError, ScanWriteError
from .las import LAS_SYNTHETIC_DIM, write_las, write_las_points
from .meshes import MESH_WRITE_EXTENSIONS, write_mesh
from .ply import write_points_ply
from .read import SUPPORTED_EXTENSIONS, read_scan
from .stage import Load

__all__ = ["Load", "ScanReadError", "ScanWriteError", "SUPPORTED_EXTENSIONS", "MESH_WRITE_EXTENSIONS",
           "LAS_SYNTHETIC_DIM", "read_scan", "write_points_ply", "write_las", "write_las_points", "write_mesh",
           "atomic_write", "atomic_path"]
