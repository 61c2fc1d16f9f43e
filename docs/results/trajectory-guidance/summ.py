"""Per-episode summary of eval JSON reports (.json or .json.gz): success, grasp, max opening, guided chunks."""

import gzip
import json
import sys


def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))

for f in sys.argv[1:]:
    d = load(f)
    E = d['episodes']
    print(f, d['cell'].get('guidance_trajectory'), f"success {sum(e['success'] for e in E)}/{len(E)}",
          f"ever_grasped {sum(e['ever_grasped'] for e in E)}", f"grasped_at_end {sum(e['grasped'] for e in E)}")
    for e in E:
        s = e['spec']
        print(f"  {s.get('instance', s.get('object'))!s:>4} seed {s.get('seed')} succ {int(e['success'])} ever_gr {int(e['ever_grasped'])} "
              f"gr_end {int(e['grasped'])} max_open {e['max_opening']:.3f} final {e['final_opening']:.3f} steps {e['steps']} "
              f"guided {e['guidance_chunks']}/{e['n_chunks']} cerr {e['contact_error']:.3f}")
