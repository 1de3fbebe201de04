"""An analyst's view: reads a Parquet sink's directory with pyarrow and with DuckDB and prints,
per table, the row count each sees and a few aggregates, as one JSON object."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import duckdb
import pyarrow.dataset as ds


def main() -> int:
    root = Path(sys.argv[1])
    out: dict[str, dict[str, object]] = {}
    con = duckdb.connect()
    for table in ["position", "window", "prediction"]:
        d = ds.dataset(root / table, format="parquet", partitioning="hive")
        t = d.to_table()
        glob = str(root / table / "**" / "*.parquet")
        n_duck = con.execute(
            f"SELECT count(*) FROM read_parquet('{glob}', hive_partitioning = true)"
        ).fetchone()
        dates = con.execute(
            f"SELECT DISTINCT date FROM read_parquet('{glob}', hive_partitioning = true)"
        ).fetchall()
        info: dict[str, object] = {
            "pyarrow_rows": t.num_rows,
            "duckdb_rows": n_duck[0] if n_duck else None,
            "dates": sorted(str(r[0]) for r in dates),
            "columns": t.schema.names,
        }
        if table == "prediction":
            # Point 1's x of every prediction, via DuckDB's list indexing (1-based).
            s = con.execute(
                f"SELECT sum(x[1]), count(DISTINCT vehicle) FROM read_parquet('{glob}')"
            ).fetchone()
            info["sum_x1"] = s[0] if s else None
            info["vehicles"] = s[1] if s else None
        out[table] = info
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
