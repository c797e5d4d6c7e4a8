"""Per-image share of matched keypoints a model explains, over cached screwcal models (evidence for a pose test).

For every cached screwcal run (bench_policy.py's cache, /work/bench_cache) of the scenes given: for each registered
image, its observations (points2D with a 3D point) over its keypoints that take part in a verified inlier match
with another registered image; one JSON line per run with the model's median share and its lowest image.

  python scripts/probe_match_share.py OUT.jsonl SCENE [SCENE ...]
"""
import json
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pycolmap

from colmap_screwcal.console import quiet_pycolmap; quiet_pycolmap()
R=Path('/work/bench_cache/runs')
out=open(sys.argv[1],'w')
for scene in sys.argv[2:]:
    dbp=Path(f'/work/bench_cache/db/{scene}/sift1600/database.db')
    if not dbp.is_file(): continue
    con=sqlite3.connect(f'file:{dbp}?mode=ro',uri=True)
    geo=[]
    for pid,rows,data in con.execute('select pair_id, rows, data from two_view_geometries where rows>0'):
        i2=pid % 2147483647; i1=(pid-i2)//2147483647
        geo.append((i1,i2,np.frombuffer(data,dtype=np.uint32).reshape(-1,2)))
    names={int(i):n for i,n in con.execute('select image_id, name from images')}
    for seed in range(3):
        sp=[p for p in (R/scene/'screwcal'/f'seed{seed}').rglob('cameras.bin')]
        if not sp: continue
        rec=pycolmap.Reconstruction(str(sp[0].parent))
        byname={rec.image(i).name:int(i) for i in rec.reg_image_ids()}
        reg_db={i for i,n in names.items() if n in byname}
        shares={}
        for i in reg_db:
            kp=set()
            for i1,i2,m in geo:
                if i==i1 and i2 in reg_db: kp.update(m[:,0].tolist())
                elif i==i2 and i1 in reg_db: kp.update(m[:,1].tolist())
            im=rec.image(byname[names[i]])
            obs=sum(1 for p in im.points2D if p.has_point3D())
            shares[names[i]]=(obs,len(kp),obs/max(len(kp),1))
        v=np.array([x[2] for x in shares.values()]); med=float(np.median(v))
        worst=min(shares.items(), key=lambda kv: kv[1][2])
        row={"scene":scene,"seed":seed,"median_share":med,"min_image":worst[0],"min_obs":worst[1][0],"min_matched":worst[1][1],"min_share":worst[1][2],"min_over_median":worst[1][2]/med}
        out.write(json.dumps(row)+"\n"); out.flush()
        print(scene, seed, f"median {med:.3f} min {worst[0]} {worst[1][0]}/{worst[1][1]} = {worst[1][2]:.3f} ({worst[1][2]/med:.2f}x)", flush=True)
