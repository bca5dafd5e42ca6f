from eegexp.reporting.tables import PIPELINE_CHECK_EPOCHS


rule evaluate:
    input:
        model=L.run(RUN).model,
        dataset=L.dataset("test").meta,
        calibration=L.dataset("train").meta,  # onnxruntime_int8's quantization ranges
        manual=L.manual,
        truth=truth_of("test"),
        code=stage_code("evaluate"),
    output:
        metrics=L.run(RUN).metrics,
        predictions=L.run(RUN).predictions,
    log:
        L.log("evaluate", RUN),
    benchmark:
        L.benchmark("evaluate", RUN)
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        calibration=lambda wc, input: Path(input.calibration).parent,
        out=lambda wc, output: Path(output.metrics).parent,
        config=job_config("evaluate"),
        cmd=stage("evaluate"),
        split=Command("evaluate.split=test"),  # Command: the split names the outputs, never a rerun by itself
    conda:
        CONDA_ENV
    threads: CFG.grid.threads
    resources:
        gpu=1,
        mem_mb=4000,
        runtime=30,
    shell:
        "{params.cmd} model={wildcards.arch} modality={wildcards.modality} target={wildcards.target}"
        " evaluate.dataset_dir={params.dataset} evaluate.calibration_dataset_dir={params.calibration}"
        " evaluate.manual={input.manual} {params.split} out_dir={params.out} > {log} 2>&1"


# the other test splits (unseen phantoms, ...): metrics.{split}.json, predictions.{split}.parquet
use rule evaluate as evaluate_split with:
    input:
        model=L.run(RUN).model,
        dataset=L.dataset("{split}").meta,
        calibration=L.dataset("train").meta,
        manual=L.manual,
        truth=lambda wc: truth_of(wc.split),
        code=stage_code("evaluate"),
    output:
        metrics=L.run(RUN).metrics_of("{split}"),
        predictions=L.run(RUN).predictions_of("{split}"),
    log:
        L.log("evaluate", f"{RUN}.{{split}}"),
    benchmark:
        L.benchmark("evaluate", f"{RUN}.{{split}}")
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        calibration=lambda wc, input: Path(input.calibration).parent,
        out=lambda wc, output: Path(output.metrics).parent,
        config=job_config("evaluate"),
        cmd=stage("evaluate"),
        split=lambda wc: Command(f"evaluate.split={wc.split}"),


rule report:
    input:
        metrics=run_outputs("metrics"),
        predictions=run_outputs("predictions"),  # the qualitative figure
        history=run_outputs("history"),  # the training curves
        summaries=run_outputs("summary"),  # how each run was trained: the note above Table 1
        quality=L.label_quality,
        # the other test splits: their Table-1-like blocks
        split_metrics=[L.run(r).metrics_of(s) for r in grid_runs() for s in TEST_SPLITS if s != "test"],
        split_predictions=[L.run(r).predictions_of(s) for r in grid_runs() for s in TEST_SPLITS if s != "test"],
        split_datasets=[L.dataset(s).meta for s in TEST_SPLITS if s != "test"],
        adapted=adapt_outputs(),  # each adaptation's error against its k (adapt.md)
        adapted_predictions=[Path(m).with_name(Path(m).name.replace("metrics.", "predictions.").replace(".json",
                                                                                                ".parquet"))
                             for m in adapt_outputs()],
        adapted_summaries=[Path(m).with_name("train.json") for m in adapt_outputs()],
        # adapt.md's errors against the truth: every test split's (the shifts' costs, the adaptations')
        adapted_truth=sorted({t for s in TEST_SPLITS for t in truth_of(s)}) if ADAPT_SESSIONS else [],
        calibration=L.calibration.report,
        dataset=L.dataset("test").meta,
        manual=L.manual,
        models=[f"conf/model/{a}.yaml" for a in CFG.grid.archs],  # the rows' short names
        paper="eegexp/data/paper_table1.csv",  # the paper's numbers beside ours
        code=stage_code("report"),
    output:
        md=L.report.file("table1.md"),
        html=report(L.report.file("table1.html"), caption="../report/table1.rst", category="Table 1"),
        tex=L.report.file("table1.tex"),
        csv=report(L.report.file("table1.csv"), caption="../report/table1_csv.rst", category="Table 1"),
        calibration=L.report.file("calibration.md"),
        calibration_html=report(L.report.file("calibration.html"), caption="../report/calibration.rst",
                                category="Calibration"),
        latency=L.report.file("latency.csv"),
        qualitative=report(L.report.figure("qualitative.png"), caption="../report/qualitative.rst",
                           category="Figures"),
        curves=report(L.report.figure("training_curves.png"), caption="../report/curves.rst", category="Figures"),
        per_electrode=report(L.report.figure("per_electrode.png"), caption="../report/per_electrode.rst",
                             category="Figures"),
        **({"splits_md": L.report.splits_md, "splits_csv": L.report.splits_csv,
            "splits_figure": report(L.report.splits_figure, caption="../report/splits.rst", category="Figures")}
           if len(TEST_SPLITS) > 1 else {}),
        **({"adapt_md": L.report.adapt_md, "adapt_csv": L.report.adapt_csv,
            "adapt_figure": report(L.report.adapt_figure, caption="../report/adapt.rst", category="Figures")}
           if ADAPT_SESSIONS else {}),
    log:
        L.log("report"),
    benchmark:
        L.benchmark("report")
    params:
        runs=lambda wc, input: Path(input.metrics[0]).parent.parent,
        dataset=lambda wc, input: Path(input.dataset).parent,
        out=lambda wc, output: Path(output.md).parent,
        config=job_config("report"),
        cmd=stage("report"),
        # for the captions of Snakemake's HTML report
        experiment=CFG.experiment_name,
        frames={s: CFG.capture.sessions[s].n_frames for s in ("train", "test")},
        epochs=CFG.train.epochs,
        scale=CFG.dataset.scale,
        pipeline_check=CFG.train.epochs <= PIPELINE_CHECK_EPOCHS,
    conda:
        CONDA_ENV
    threads: 2  # the figures are drawn beside the tables (report.workers)
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.cmd} report.runs_dir={params.runs} report.label_quality={input.quality} report.workers={threads}"
        " report.calibration={input.calibration} evaluate.dataset_dir={params.dataset}"
        " evaluate.manual={input.manual}"
        " out_dir={params.out} > {log} 2>&1"


# every run of the grid and the report in MLflow and as TensorBoard event files (tracking.*), one job after
# the report: the trainings import no tracking library. The store under tracking/ outlives reruns, so a run
# logged once is not logged again
rule track:
    input:
        metrics=run_outputs("metrics"),
        history=run_outputs("history"),
        summaries=run_outputs("summary"),
        table=L.report.file("table1.md"),
        figures=[L.report.figure(n) for n in ("qualitative.png", "training_curves.png", "per_electrode.png")],
        code=stage_code("track"),
    output:
        runs=L.tracking.runs,
    log:
        L.log("track"),
    benchmark:
        L.benchmark("track")
    params:
        out=lambda wc, output: Path(output.runs).parent,
        config=job_config("track"),
        cmd=stage("track"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.cmd} out_dir={params.out} > {log} 2>&1"
