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
        md=report(f"{ROOT}/report/table1.md", caption="../report/table1.rst", category="Table 1"),
        tex=f"{ROOT}/report/table1.tex",
        csv=f"{ROOT}/report/table1.csv",
        calibration=f"{ROOT}/report/calibration.md",
        qualitative=report(f"{ROOT}/report/figures/qualitative.png", caption="../report/qualitative.rst",
                           category="Figures"),
        curves=report(f"{ROOT}/report/figures/training_curves.png", caption="../report/curves.rst",
                      category="Figures"),
    log:
        f"{ROOT}/logs/report.log",
    benchmark:
        f"{ROOT}/benchmarks/report.tsv"
    params:
        runs=lambda wc, input: Path(input.metrics[0]).parent.parent,
        out=lambda wc, output: Path(output.md).parent,
        cmd=stage("report"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.cmd} report.runs_dir={params.runs} report.label_quality={input.quality}"
        " report.calibration={input.calibration} evaluate.dataset_dir={params.runs}/../dataset/test"
        " out_dir={params.out} > {log} 2>&1"
