"""Stress run: N seeded random tasks on both robots, both methods (the same as ``qpmp.stress``).

python experiments/stress.py [--n 1000] [--seed 7] [--out stress.json]
"""

from qpmp.stress import main

if __name__ == "__main__":
    raise SystemExit(main())
