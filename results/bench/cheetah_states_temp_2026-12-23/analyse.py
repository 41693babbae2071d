import csv, json, numpy as np
from scipy import stats
def final(f):
    return [float(x['return']) for x in csv.DictReader(open(f)) if int(x['env_step']) == 100000][0]
ours = [final(f'results/bench/cheetah_states_temp_2026-12-23/temp_s{s}_100k_eval.csv') for s in range(4)]
ccem = [final(f'results/bench/cheetah_states_2026-12-20/ccem_s{s}_100k_eval.csv') for s in range(5)]
td = [final(f'results/bench/cheetah_states_2026-12-20/tdmpc_s{s}_100k_eval.csv') for s in range(5)]
for name, x in [('temp', ours), ('ccem', ccem), ('tdmpc', td)]:
    print(name, [round(v, 1) for v in x], f'{np.mean(x):.0f} ± {np.std(x, ddof=1):.0f}')
print('temp vs ccem (fixed test)', stats.ttest_ind(ours, ccem, equal_var=False))
print('temp vs tdmpc (not fixed)', stats.ttest_ind(ours, td, equal_var=False))
for s in range(4):
    r = [json.loads(l) for l in open(f'results/bench/cheetah_states_temp_2026-12-23/temp_s{s}_100k_metrics.jsonl')][-1]
    c = [float(x['return']) for x in csv.DictReader(open(f'results/bench/cheetah_states_temp_2026-12-23/temp_s{s}_100k_eval.csv'))]
    print(s, 'planner_std', round(r['planner_std'], 3), 'latent_scale', round(r['latent_scale'], 2), '20k/50k/100k', round(c[3]), round(c[9]), round(c[19]))
