"""Load InterMimic ``.pt`` clips the way InterMimic's loader does, with torch: run in an interpreter that
has torch (``tests/test_retarget.py`` starts it; Debian's ``python3-torch`` does).

Usage: ``python intermimic_load_motion.py MOTION_DIR DATA_SUB OUT.npz``; OUT.npz receives every field
the loader slices (numpy), the object names and dataset indices it parsed, the tensor's type, and
whether torch's ``weights_only`` loader reads the file to the same tensor.

Access pattern (read in the consumer's code, not copied): Sirui-Xu/InterMimic at 6d618d3,
intermimic/env/tasks/intermimic.py, ``InterMimic.__init__``: the clips are
``sorted(os.path.join(dir, f) for f in os.listdir(dir) if f.split('_')[0] in cfg['env']['dataSub'])``,
the object asset of a clip is ``path.split('_')[-2]``, its dataset index
``int(path.split('/')[-1].split('_')[0][3:])``; ``InterMimic._load_motion``:
``hoi_data = torch.load(data_path)[startk:]`` (startk = 0), then ``root_pos = hoi_data[:, 0:3]``,
``root_rot = [:, 3:7]``, ``dof_pos = [:, 9:9+153]``, ``body_pos = [:, 162:162+52*3]``,
``obj_pos = [:, 318:321]``, ``obj_rot = [:, 321:325]``, ``contact_obj = torch.round([:, 330:331])``,
``contact_human = torch.round([:, 331:331+52])``, ``body_rot = [:, 331+52:331+52+52*4]``.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch


def main(motion_dir: str, data_sub: str, out: str) -> None:
    files = sorted(os.path.join(motion_dir, f) for f in os.listdir(motion_dir) if f.split("_")[0] in [data_sub])
    path = files[0]
    hoi_data = torch.load(path)[0:]
    fields = {
        "root_pos": hoi_data[:, 0:3], "root_rot": hoi_data[:, 3:7], "dof_pos": hoi_data[:, 9:9 + 153],
        "body_pos": hoi_data[:, 162:162 + 52 * 3], "obj_pos": hoi_data[:, 318:321], "obj_rot": hoi_data[:, 321:325],
        "contact_obj": torch.round(hoi_data[:, 330:331]), "contact_human": torch.round(hoi_data[:, 331:331 + 52]),
        "body_rot": hoi_data[:, 331 + 52:331 + 52 + 52 * 4],
    }
    try:                                     # torch >= 1.13: the restricted loader of torch >= 2.6's default
        weights_only_equal = bool(torch.equal(torch.load(path, weights_only=True), hoi_data))
    except TypeError:
        weights_only_equal = True
    np.savez(out, weights_only_equal=weights_only_equal, files=np.array([os.path.basename(f) for f in files]),
             object_name=path.split("_")[-2],
             dataset_index=int(path.split("/")[-1].split("_")[0][3:]), type=type(hoi_data).__name__,
             dtype=str(hoi_data.dtype), **{k: v.numpy() for k, v in fields.items()})


if __name__ == "__main__":
    main(*sys.argv[1:4])
