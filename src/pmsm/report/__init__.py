"""Reports: the generated Markdown tables, the HTML report and its figures."""
