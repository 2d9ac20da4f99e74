fn main() {
    println!("furuta: work in progress");
}
