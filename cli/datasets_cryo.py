"""``isur datasets make-phantoms`` and ``isur datasets import-kits``: cryoablation case sets."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import atomic_output_dir, echo_json, force_option, json_option, progress


def _summary(manifest: dict, out: Path) -> dict:
    return {"out": str(out), "n_cases": len(manifest["cases"]), **{k: v for k, v in manifest.items() if k not in ("generator",)}}


@click.command("make-phantoms")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder (one sub-folder per case).")
@click.option("--case", "case_ids", multiple=True, help="Generate only this case id (repeatable); default: all.")
@force_option
@json_option
def make_phantoms(out: Path, case_ids: tuple[str, ...], force: bool, as_json: bool) -> None:
    """Generate the kidney-box phantom cases (thesis phantom and variants) with a manifest.

    Deterministic: the same isur version writes the same meshes and cases. Each case folder holds
    case.yaml and meshes/*.stl (RAS mm); manifest.json lists every case with its tumour diameter,
    location and expected feasibility.
    """
    from cli.common import CommandError
    from cryoplan import phantoms

    known = [s.case_id for s in phantoms.phantom_specs()]
    unknown = [c for c in case_ids if c not in known]
    if unknown:
        raise CommandError(f"unknown phantom case {unknown[0]!r} (known: {', '.join(known)})")
    ids = list(case_ids) or None
    with atomic_output_dir(out, force) as tmp, progress("phantoms", total=len(ids or known)) as advance:
        manifest = phantoms.write_phantoms(tmp, ids, progress=lambda n, what: advance(n, f"phantoms: {what}"))
    if as_json:
        echo_json(_summary(manifest, out))
    else:
        click.echo(f"wrote {len(manifest['cases'])} phantom cases to {out}")


@click.command("import-kits")
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder (one sub-folder per tumour).")
@click.option("--min-tumor-ml", type=click.FloatRange(min=0.0), default=None,
              help="Skip tumour components smaller than this volume [default: 0.5 mL].")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Import only the first N case folders (sorted).")
@click.option("--max-probes", type=click.IntRange(1, 25), default=None,
              help="Write constraints.max_probes into every case [default: the case schema's default].")
@click.option("--skip-bad", is_flag=True, help="List unreadable or invalid source cases in the manifest instead of stopping.")
@force_option
@json_option
def import_kits(src: Path, out: Path, min_tumor_ml: float | None, limit: int | None, max_probes: int | None,
                skip_bad: bool, force: bool, as_json: bool) -> None:
    """Turn a KiTS19-layout folder (case_XXXXX/segmentation.nii.gz) into cryo cases.

    One case per tumour connected component: the real kidney and tumour surfaces (through the NIfTI
    affine, whatever the storage order) in a template torso with skin, ribs 11-12, spine and the
    liver or spleen by side, and a 15 x 15 insertion grid on the posterior skin above the tumour.
    """
    from cryoplan import kits

    min_ml = kits.MIN_TUMOR_VOLUME_ML if min_tumor_ml is None else min_tumor_ml
    cases = kits.find_cases(src)
    if limit is not None:
        cases = cases[:limit]
    with atomic_output_dir(out, force) as tmp, progress("import-kits", total=len(cases)) as advance:
        manifest = kits.import_kits(src, tmp, min_ml, skip_bad=skip_bad, case_dirs=cases, max_probes=max_probes,
                                    progress=lambda n, what: advance(n, f"import-kits: {what}"))
    if as_json:
        echo_json(_summary(manifest, out))
    else:
        click.echo(f"wrote {len(manifest['cases'])} cases from {len(cases)} KiTS19 folders to {out}"
                   + (f" ({len(manifest['failed'])} failed)" if manifest["failed"] else ""))
