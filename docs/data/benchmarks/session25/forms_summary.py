import csv,statistics as st,glob,sys,os
root = sys.argv[1] if len(sys.argv) > 1 else "/tmp/auto"
for d in sorted(glob.glob(root+"/*.dense"))+sorted(glob.glob(root+"/*.low_rank")):
    if not os.path.isdir(d): continue
    rows=[]
    for f in sorted(glob.glob(d+'/trial_*/metrics.csv')):
        for r in csv.DictReader(open(f)):
            if r['update']!='0': rows.append(r)
    if not rows: continue
    med=lambda c: st.median(float(r[c]) for r in rows)
    tot=lambda c: sum(float(r[c] or 0) for r in rows)
    fin=[r for r in rows][-1]
    print(f"{os.path.basename(d):26s} n={len(rows):2d} upd med {med('update_seconds'):6.2f} max {max(float(r['update_seconds']) for r in rows):6.2f} build {med('qp_build_seconds'):5.2f} solve {med('qp_solve_seconds'):5.2f} lifted {med('lifted_seconds'):5.2f} it/upd {tot('qp_iterations')/len(rows):6.1f} reopt/upd {tot('reoptimizations')/len(rows):4.1f} dist {fin['terminal_distance_mean']}")
