rule evaluate:
    input:
        model=f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/model.pt",
        dataset=f"{ROOT}/dataset/test/meta.json",
        manual=f"{ROOT}/annotations/manual.csv",
        code=sources("evaluate.py", "metrics.py"),
    output:
        metrics=f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/metrics.json",
        predictions=f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/predictions.parquet",
    log:
        f"{ROOT}/logs/evaluate.{{arch}}-{{modality}}-{{target}}.log",
    benchmark:
        f"{ROOT}/benchmarks/evaluate.{{arch}}-{{modality}}-{{target}}.tsv"
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        out=lambda wc, output: Path(output.metrics).parent,
        config=config_hash("evaluate"),
        cmd=stage("evaluate"),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        gpu=1,
        mem_mb=4000,
        runtime=30,
    shell:
        "{params.cmd} model={wildcards.arch} modality={wildcards.modality} target={wildcards.target}"
        " evaluate.dataset_dir={params.dataset} evaluate.manual={input.manual} out_dir={params.out} > {log} 2>&1"


rule report:
    input:
        metrics=run_outputs("metrics.json"),
        quality=f"{ROOT}/labels/quality.csv",
        calibration=f"{ROOT}/calibration/report.csv",
        dataset=f"{ROOT}/dataset/test/meta.json",
        code=sources("report.py", "figures.py"),
    output:
        md=f"{ROOT}/report/table1.md",
        html=report(f"{ROOT}/report/table1.html", caption="../report/table1.rst", category="Table 1"),
        tex=f"{ROOT}/report/table1.tex",
        csv=report(f"{ROOT}/report/table1.csv", caption="../report/table1_csv.rst", category="Table 1"),
        calibration=f"{ROOT}/report/calibration.md",
        calibration_html=report(f"{ROOT}/report/calibration.html", caption="../report/calibration.rst",
                                category="Calibration"),
        qualitative=report(f"{ROOT}/report/figures/qualitative.png", caption="../report/qualitative.rst",
                           category="Figures"),
        curves=report(f"{ROOT}/report/figures/training_curves.png", caption="../report/curves.rst",
                      category="Figures"),
        per_electrode=report(f"{ROOT}/report/figures/per_electrode.png", caption="../report/per_electrode.rst",
                             category="Figures"),
    log:
        f"{ROOT}/logs/report.log",
    benchmark:
        f"{ROOT}/benchmarks/report.tsv"
    params:
        runs=lambda wc, input: Path(input.metrics[0]).parent.parent,
        out=lambda wc, output: Path(output.md).parent,
        cmd=stage("report"),
        # for the captions of Snakemake's HTML report
        experiment=CFG.experiment_name,
        frames={s: CFG.capture.sessions[s].n_frames for s in ("train", "test")},
        epochs=CFG.train.epochs,
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.cmd} report.runs_dir={params.runs} report.label_quality={input.quality}"
        " report.calibration={input.calibration} evaluate.dataset_dir={params.runs}/../dataset/test"
        " out_dir={params.out} > {log} 2>&1"
