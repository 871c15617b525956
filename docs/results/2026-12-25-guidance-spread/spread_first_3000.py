"""Exploration shares of guidance trials over their first 3,000 steps (usage: python spread_first_3000.py RUN_DIR...)."""
import sys, pandas as pd
for path in sys.argv[1:]:
    d = pd.read_csv(f"{path}/choices.csv"); d = d[d.global_step <= 3000]
    e = d[d.explored == 1]; g = d[d.guided == 1]
    worst = 0; wa = None
    for w0 in range(1000, 3000, 100):
        x = e[(e.global_step >= w0) & (e.global_step < w0 + 500)]
        if len(x) >= 20:
            vc = x.action.value_counts(normalize=True)
            if vc.iloc[0] > worst: worst, wa = vc.iloc[0], vc.index[0]
    after = e[e.global_step >= 1000]
    print(path.split("/")[-1], "explored", len(e), "guided", len(g), "share(after1k)", after.action.value_counts(normalize=True).round(2).head(4).to_dict(),
          "worst500", round(worst, 2), wa, "never", sorted(set(range(10)) - set(after.action)))
