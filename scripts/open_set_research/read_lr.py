# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading only: upper bound of a linear rule fitted on the test sets themselves."""
import sys; sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from read_thr import *
from sklearn.linear_model import LogisticRegression
keys = [k for k in kb if not k.startswith("sift_frac9") and (len(sys.argv) < 2 or not any(k.startswith(p) for p in sys.argv[1].split(",")))]
def X(d): return np.nan_to_num(np.stack([d[k] for k in keys], 1), nan=0.0)
Xk = np.concatenate([X(tb[s]) for s in SETS]); Xu = X(mfu)
mu, sd = Xk.mean(0), Xk.std(0) + 1e-9
lr = LogisticRegression(C=10, max_iter=5000, class_weight='balanced').fit((np.r_[Xk, Xu] - mu) / sd, np.r_[np.zeros(len(Xk)), np.ones(len(Xu))])
sc = lambda d: lr.decision_function((X(d) - mu) / sd)
v = [sc(tb[s]) for s in SETS]; t = max(np.quantile(x, 0.97) for x in v)
print('bundled LR on test: recall mf %.1f, FU %s' % (100*np.mean(sc(mfu) > t), ' '.join('%.1f' % (100*np.mean(x > t)) for x in v)))
for k, w in sorted(zip(keys, lr.coef_[0]), key=lambda a: -abs(a[1]))[:8]: print('   %-16s %+.2f' % (k, w))
